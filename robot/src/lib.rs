//! Farhand robot: a 6-axis arm model, kinematics, limits, a simulated arm and the paper's task
//! scenes with tool collision. Pure and fixed-step: no I/O, no clock (time is an argument), no
//! printing; builds for `wasm32-unknown-unknown`.
//!
//! ```text
//!   urdf/farhand_arm.urdf --urdf-rs (from &str)--> ArmModel (6 revolute joints, limits)
//!                                                    |  fk / frames / jacobian
//!                                                    v
//!   Command (SI, base frame) --> SimArm::command --> plan --step(dt)--> IkSolver (DLS, seeded)
//!   push_target(Pose) at ~90 Hz ------^                      |
//!   set_operator_fresh(bool) (dead-man) ---> hold            v
//!                                         joint limiter (vel x scale, accel, position envelope)
//!                                                            |
//!                         Scene (plates, parry3d-f64) <-- guard: workspace box + collision
//!                                                            |
//!                                                            v
//!                                       RobotStatus (joints, EE pose, gripper, flags, contacts)
//! ```
//!
//! Frames follow ROS REP 103: x forward, y left, z up; metres, radians and seconds everywhere
//! inside. The only millimetre field is [`RobotStatus::ee_mm`].
//!
//! Math types: nalgebra 0.35 (`f64`) throughout — the workspace's version. The `k` crate was not
//! used because 0.32 pins nalgebra 0.30 (and urdf-rs 0.9); the IK is our own damped least squares
//! on fixed-size nalgebra matrices (see [`kinematics`]). Collision uses parry3d-f64 0.31, whose
//! math is glam (`DVec3`/`DPose3`); conversion happens only inside [`scene`]. The public API uses
//! nalgebra `Isometry3<f64>` and, at the serialisable edge, the plain [`Pose`] (position +
//! quaternion `[x, y, z, w]`).
//!
//! Typical use (the server's robot agent):
//!
//! ```
//! use farhand_robot::{Command, SimArm};
//! let mut arm = SimArm::farhand_default();
//! arm.command(Command::MoveBy { delta: [0.0, 0.1, 0.0] }).unwrap(); // 10 cm left
//! let dt = arm.params().control_period();
//! for _ in 0..300 {
//!     arm.step(dt).unwrap();
//! }
//! let s = arm.status();
//! assert!(!s.flags.moving);
//! ```
#![warn(missing_docs)]

pub mod body;
pub mod error;
pub mod eval;
pub mod kinematics;
pub mod model;
pub mod scene;
pub mod sim;
pub mod state;

pub use error::{IkError, ModelError, SimError};
pub use eval::{IkAccuracyReport, ik_accuracy, ik_accuracy_default};
pub use kinematics::{ChainFrames, IkParams, IkSolution, IkSolver};
pub use model::{ArmModel, DOF, FARHAND_ARM_URDF, FARHAND_TCP_LINK, JointSpec, Joints};
pub use scene::{Contact, CutoutShape, Plate, PlateDrawing, Scene, ToolGeometry, ToolPart};
pub use sim::{Command, FOLLOW_STANDOFF_M, SELF_CLEARANCE_M, SimArm, SimParams, TOUCH_SLACK_M};
pub use state::{
    Activity, GripperCommand, GripperParams, GripperState, Pose, RobotStatus, StatusFlags,
    Workspace,
};
