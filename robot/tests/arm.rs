//! Behaviour of the simulated arm: kinematics over the workspace, commands, stops, limits, plates.

use farhand_robot::eval::tool_down;
use farhand_robot::{
    Activity, ArmModel, Command, GripperCommand, IkSolver, Pose, RobotStatus, Scene, SimArm,
    SimError, SimParams, ik_accuracy,
};
use nalgebra::{Isometry3, Translation3, Vector3};
use proptest::prelude::*;

const DT: f64 = 0.01;

fn run(arm: &mut SimArm, seconds: f64) {
    let n = (seconds / DT).round() as usize;
    for _ in 0..n {
        arm.step(DT).unwrap();
    }
}

fn run_until_settled(arm: &mut SimArm, max_seconds: f64) {
    let mut t = 0.0;
    while !arm.is_settled() {
        arm.step(DT).unwrap();
        t += DT;
        assert!(
            t < max_seconds,
            "not settled after {max_seconds} s: {:?}",
            arm.status()
        );
    }
}

fn pos(arm: &SimArm) -> Vector3<f64> {
    arm.tcp_pose().translation.vector
}

#[test]
fn ik_round_trip_over_the_workspace_grid() {
    let model = ArmModel::farhand_arm();
    let solver = IkSolver::default();
    let ws = SimParams::default().workspace;
    let home = SimParams::default().home;
    let orientations = [
        tool_down(0.0, 0.0),
        tool_down(0.8, 0.0),
        tool_down(-1.2, 0.25),
        tool_down(0.3, -0.25),
    ];
    let r = ik_accuracy(&model, &solver, &ws, 7, &orientations, &home);
    assert_eq!(r.samples, 7 * 7 * 7 * 4);
    assert_eq!(r.converged, r.samples, "failures: {:?}", r.failures);
    assert!(r.max_position_error_m < 1e-4, "{}", r.max_position_error_m);
    assert!(r.max_orientation_error_rad < 1e-3);
}

#[test]
fn ik_reaches_the_corner_close_to_the_base_at_table_height() {
    // x 0.20-0.30 m, z 0-2 cm, tool within 0.3 rad of straight down, from home: 3 of 20 000
    // such targets (x 0.20-0.23 m, nearly straight down) stopped 4 mm short from every seed
    // until the seeds had the wrist bent the other way too (found by the round-trip property)
    let model = ArmModel::farhand_arm();
    let solver = IkSolver::default();
    let home = SimParams::default().home;
    let mut x = 777u64;
    let mut unit = || {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut failed = Vec::new();
    for _ in 0..20_000 {
        let p = Vector3::new(0.20 + unit() * 0.1, -0.3 + unit() * 0.6, unit() * 0.02);
        let (yaw, tilt) = ((unit() - 0.5) * 3.0, (unit() - 0.5) * 0.6);
        let target = Isometry3::from_parts(Translation3::from(p), tool_down(yaw, tilt));
        if solver.solve(&model, &target, &home).is_err() {
            failed.push((p, yaw, tilt));
        }
    }
    assert!(
        failed.is_empty(),
        "{} failed: {:?}",
        failed.len(),
        &failed[..failed.len().min(3)]
    );
    // the case the property found
    let near = Isometry3::from_parts(
        Translation3::new(0.2212, 0.1135, 0.0),
        tool_down(0.0, 0.0593),
    );
    assert!(solver.solve(&model, &near, &home).is_ok());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Seeded from the current joints (a nearby pose), IK lands within 0.1 mm and inside limits.
    #[test]
    fn ik_round_trip_from_current_joints(
        fx in 0.0..1.0f64, fy in 0.0..1.0f64, fz in 0.0..1.0f64,
        yaw in -1.5..1.5f64, tilt in -0.3..0.3f64,
        dx in -0.05..0.05f64, dy in -0.05..0.05f64, dz in -0.05..0.05f64,
    ) {
        let model = ArmModel::farhand_arm();
        let solver = IkSolver::default();
        let ws = SimParams::default().workspace;
        let p = Vector3::new(
            ws.min[0] + fx * (ws.max[0] - ws.min[0]),
            ws.min[1] + fy * (ws.max[1] - ws.min[1]),
            ws.min[2] + fz * (ws.max[2] - ws.min[2]),
        );
        let rot = tool_down(yaw, tilt);
        // "current" joints: a solution for a pose a few cm away
        let near = Isometry3::from_parts(Translation3::from(p + Vector3::new(dx, dy, dz)), rot);
        let current = solver.solve(&model, &near, &SimParams::default().home).unwrap().joints;
        let target = Isometry3::from_parts(Translation3::from(p), rot);
        let s = solver.solve(&model, &target, &current).unwrap();
        prop_assert!(model.within_limits(&s.joints));
        let got = model.fk(&s.joints);
        prop_assert!((got.translation.vector - p).norm() < 1e-4);
        prop_assert!(got.rotation.angle_to(&rot) < 1e-3);
    }
}

#[test]
fn move_left_10cm_ends_100mm_to_plus_y() {
    let mut arm = SimArm::farhand_default();
    let p0 = pos(&arm);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.1, 0.0],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    let d = (pos(&arm) - p0) * 1e3;
    assert!((d.y - 100.0).abs() < 1.0, "{d}");
    assert!(d.x.abs() < 1.0 && d.z.abs() < 1.0, "{d}");
    // straight line: the TCP stayed near the segment all along (checked on a second move)
    let p1 = pos(&arm);
    arm.command(Command::MoveAlong {
        direction: [1.0, -1.0, 0.0],
        distance: 0.05,
    })
    .unwrap();
    let mut worst: f64 = 0.0;
    while !arm.is_settled() {
        arm.step(DT).unwrap();
        let r = pos(&arm) - p1;
        let u = Vector3::new(1.0, -1.0, 0.0).normalize();
        worst = worst.max((r - u * r.dot(&u)).norm());
    }
    let d = pos(&arm) - p1;
    let e = Vector3::new(1.0, -1.0, 0.0).normalize() * 0.05;
    assert!((d - e).norm() < 1e-3, "{d}");
    assert!(worst < 1e-3, "path deviation {worst}");
}

#[test]
fn speed_limit_and_faster_slower() {
    let mut arm = SimArm::farhand_default();
    let p = arm.params().clone();
    arm.command(Command::MoveBy {
        delta: [0.0, -0.25, 0.0],
    })
    .unwrap();
    let mut top: f64 = 0.0;
    while !arm.is_settled() {
        arm.step(DT).unwrap();
        top = top.max(arm.status().ee_speed);
    }
    let limit = p.max_linear_speed * p.default_speed_scale;
    assert!(top <= limit * 1.02, "{top} > {limit}");
    assert!(
        top >= limit * 0.9,
        "cruise speed {top} never reached {limit}"
    );
    arm.command(Command::Faster).unwrap();
    assert!((arm.status().speed_scale - p.default_speed_scale * p.speed_step).abs() < 1e-12);
    arm.command(Command::SetSpeed(5.0)).unwrap();
    assert_eq!(arm.status().speed_scale, 1.0);
    arm.command(Command::Slower).unwrap();
    assert!((arm.status().speed_scale - 1.0 / p.speed_step).abs() < 1e-12);
    assert!(arm.command(Command::SetSpeed(f64::NAN)).is_err());
}

#[test]
fn outside_workspace_is_rejected_not_clipped() {
    let mut arm = SimArm::farhand_default();
    let q0 = arm.joints();
    let e = arm
        .command(Command::MoveBy {
            delta: [0.0, 1.0, 0.0],
        })
        .unwrap_err();
    assert!(matches!(e, SimError::OutsideWorkspace { .. }), "{e}");
    assert!(e.to_string().contains("outside the workspace"));
    run(&mut arm, 0.5);
    assert_eq!(arm.joints(), q0);
    assert_eq!(arm.status().last_error, Some(e));
    assert!(
        arm.command(Command::MoveAlong {
            direction: [0.0; 3],
            distance: 0.1
        })
        .is_err()
    );
    assert!(
        arm.command(Command::MoveBy {
            delta: [f64::NAN, 0.0, 0.0]
        })
        .is_err()
    );
    // follow targets outside the box are refused too
    arm.command(Command::Follow).unwrap();
    let far = Pose::new([2.0, 0.0, 0.2], [0.0, 1.0, 0.0, 0.0]);
    assert!(matches!(
        arm.push_target(&far),
        Err(SimError::OutsideWorkspace { .. })
    ));
}

#[test]
fn pause_stops_within_one_control_period_and_resume_finishes() {
    let mut arm = SimArm::farhand_default();
    let p0 = pos(&arm);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.15, 0.0],
    })
    .unwrap();
    run(&mut arm, 0.4); // cruising
    assert!(arm.status().ee_speed > 0.1);
    arm.command(Command::Pause).unwrap();
    arm.step(DT).unwrap();
    let s = arm.status();
    assert!(
        !s.flags.moving,
        "still moving one period after pause: {:?}",
        s.joint_velocities
    );
    assert!(s.flags.paused && s.flags.holding);
    let held = pos(&arm);
    run(&mut arm, 1.0);
    assert!((pos(&arm) - held).norm() < 1e-12);
    assert!(matches!(
        arm.command(Command::MoveBy {
            delta: [0.0, 0.01, 0.0]
        }),
        Err(SimError::Paused)
    ));
    arm.command(Command::Resume).unwrap();
    run_until_settled(&mut arm, 5.0);
    assert!(((pos(&arm) - p0).y - 0.15).abs() < 1e-3);
}

#[test]
fn emergency_stop_is_latched_until_reset() {
    let mut arm = SimArm::farhand_default();
    arm.command(Command::MoveBy {
        delta: [0.0, 0.15, 0.0],
    })
    .unwrap();
    run(&mut arm, 0.3);
    arm.command(Command::Stop).unwrap();
    arm.step(DT).unwrap();
    assert!(!arm.status().flags.moving);
    assert!(arm.status().flags.estop);
    let held = pos(&arm);
    assert_eq!(arm.command(Command::Resume), Err(SimError::EStopLatched));
    assert_eq!(arm.command(Command::Home), Err(SimError::EStopLatched));
    assert_eq!(arm.command(Command::Follow), Err(SimError::EStopLatched));
    assert_eq!(
        arm.command(Command::Gripper(GripperCommand::Close)),
        Err(SimError::EStopLatched)
    );
    run(&mut arm, 1.0);
    assert!((pos(&arm) - held).norm() < 1e-12, "moved while latched");
    arm.command(Command::Reset).unwrap();
    assert!(!arm.status().flags.estop);
    // the cancelled move does not resume by itself
    run(&mut arm, 0.5);
    assert!((pos(&arm) - held).norm() < 1e-12);
    arm.command(Command::Home).unwrap();
    run_until_settled(&mut arm, 10.0);
    let home = SimParams::default().home;
    assert!(
        arm.joints()
            .iter()
            .zip(&home)
            .all(|(a, b)| (a - b).abs() < 1e-6)
    );
}

#[test]
fn deadman_holds_and_reports() {
    let mut arm = SimArm::farhand_default();
    arm.command(Command::MoveBy {
        delta: [0.0, -0.1, 0.0],
    })
    .unwrap();
    run(&mut arm, 0.3);
    arm.set_operator_fresh(false);
    arm.step(DT).unwrap();
    let s = arm.status();
    assert!(s.flags.deadman_hold && s.flags.holding && !s.flags.moving);
    let held = pos(&arm);
    run(&mut arm, 0.5);
    assert!((pos(&arm) - held).norm() < 1e-12);
    arm.set_operator_fresh(true);
    run_until_settled(&mut arm, 5.0);
    assert!(!arm.status().flags.deadman_hold);
}

fn over(arm: &mut SimArm, target: [f64; 3]) {
    let p = pos(arm);
    arm.command(Command::MoveBy {
        delta: [target[0] - p.x, target[1] - p.y, target[2] - p.z],
    })
    .unwrap();
    run_until_settled(arm, 10.0);
}

#[test]
fn tool_pushed_into_plate_is_refused_and_the_guard_still_stops_it() {
    // a commanded move into a plate is refused before anything moves, like one into the
    // table (before: accepted, then protective-stopped by the guard part-way); the guard stays
    // the last resort where the plan did not know (here, a plate put under the moving tool)
    let mut arm = SimArm::farhand_default();
    let plate = arm.scene().plate("trajectory_plate").unwrap().clone();
    let top = plate.to_base([0.05, -0.2], 0.0); // solid area
    over(&mut arm, [top[0], top[1], top[2] + 0.03]);
    let s = arm.status();
    assert!(
        s.contacts.is_empty() && !s.flags.collision,
        "30 mm above: {:?}",
        s.contacts
    );
    let before = pos(&arm);
    let err = arm
        .command(Command::MoveBy {
            delta: [0.0, 0.0, -0.06],
        })
        .unwrap_err();
    assert!(
        matches!(&err, SimError::Unreachable { reason, target_m }
            if reason == "the peg would hit the trajectory plate"
            && (target_m[2] - top[2]).abs() < 1e-3),
        "{err:?}"
    );
    run(&mut arm, 1.0);
    let s = arm.status();
    assert!(pos(&arm) == before && !s.flags.protective_stop && s.last_error.is_some());
    // down onto it is fine
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, -0.029],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    assert!(arm.status().contacts.is_empty() && arm.status().last_error.is_none());
    // a plate 5 mm higher put under the tool on its way down: the guard stops it
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, 0.029],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, -0.029],
    })
    .unwrap();
    run(&mut arm, 0.1);
    let raised = farhand_robot::scene::Plate::new(
        "raised_plate",
        Isometry3::translation(0.45, 0.0, top[2] + 0.005),
        [0.30, 0.50, 0.01],
        Vec::new(),
        Vec::new(),
    )
    .unwrap();
    arm.set_scene(Scene::new(vec![raised]));
    run(&mut arm, 2.0);
    let s = arm.status();
    assert!(s.flags.protective_stop && s.flags.holding, "{:?}", s.flags);
    assert!(
        matches!(s.last_error, Some(SimError::Collision { .. })),
        "{:?}",
        s.last_error
    );
    let z = pos(&arm).z;
    let raised_top = top[2] + 0.005;
    assert!(
        z > raised_top - 0.002,
        "tip {z:.4} went deep into the plate (top {raised_top:.4})"
    );
    assert!(z < raised_top + 0.005, "stopped early at {z}");
    // backing off is allowed and clears the contact
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, 0.02],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    let s = arm.status();
    assert!(s.contacts.is_empty() && !s.flags.collision && !s.flags.protective_stop);
}

#[test]
fn peg_goes_into_a_hole_without_contact() {
    let mut arm = SimArm::farhand_default();
    let plate = arm.scene().plate("trajectory_plate").unwrap().clone();
    let hole = plate.cutout_centre("hole_17mm_2").unwrap();
    over(&mut arm, [hole[0], hole[1], hole[2] + 0.03]);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, -0.045],
    })
    .unwrap();
    let mut touched = false;
    while !arm.is_settled() {
        arm.step(DT).unwrap();
        touched |= arm.status().flags.collision;
    }
    assert!(!touched);
    assert!((pos(&arm).z - (hole[2] - 0.015)).abs() < 1e-3);
    assert!(arm.status().last_error.is_none());
}

/// Follows a hand that comes down from 20 mm above `at` (base frame) to `depth` below the
/// plate's top over 1 s, then moves 50 mm along +y in 2 s (90 Hz, `noise` m of tracker noise
/// per axis, uniform), then holds for 3 s: the lowest the peg's tip came relative to `top` (m),
/// whether the arm kept following without a protective stop, how far it moved and where it
/// ended.
fn follow_a_hand_down_and_along(
    at: [f64; 3],
    top: f64,
    depth: f64,
    noise: f64,
) -> (f64, bool, Vector3<f64>, Vector3<f64>) {
    let mut arm = SimArm::farhand_default();
    over(&mut arm, [at[0], at[1], top + 0.02]);
    arm.command(Command::Follow).unwrap();
    let q = arm.tcp_pose().rotation.coords;
    let quat = [q.x, q.y, q.z, q.w];
    let start = pos(&arm);
    let mut state = 12345u64;
    let mut jitter = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * noise * 12f64.sqrt()
    };
    let (mut lowest, mut kept) = (f64::INFINITY, true);
    let mut t = 0.0f64;
    let mut next_target = 0.0;
    while t < 6.0 {
        if t >= next_target {
            let z = start.z + (top - depth - start.z) * (t / 1.0).min(1.0);
            let y = start.y + 0.05 * ((t - 1.0) / 2.0).clamp(0.0, 1.0);
            let target = [start.x + jitter(), y + jitter(), z + jitter()];
            arm.push_target(&Pose::new(target, quat)).unwrap();
            next_target += 1.0 / 90.0;
        }
        arm.step(DT).unwrap();
        t += DT;
        let st = arm.status();
        lowest = lowest.min(pos(&arm).z - top);
        kept &= st.flags.following && !st.flags.protective_stop && st.last_error.is_none();
    }
    (lowest, kept, pos(&arm) - start, pos(&arm))
}

#[test]
fn a_followed_hand_below_the_plate_slides_the_tool_along_its_surface() {
    // The plate has no feel: a hand tracing it dips below its surface, by the tracker's noise
    // alone or by pressing on. Before, the target took the peg into the plate and the guard's
    // protective stop ended follow mode (at 1, 3, 10 and 30 mm below: stopped 0.4-0.7 mm
    // in, the hand's 50 mm along never followed); the target is now set down on the surface
    // and the tool slides along it, clear of it. With the tracker's 0.4 mm of noise (what a
    // robot sent raw hand poses would get; the server sends filtered ones) the joints, which
    // cannot follow the noise, dip below the lowest target by up to 0.4 mm: a touch, short of
    // the guard's 0.5 mm.
    let arm = SimArm::farhand_default();
    let plate = arm.scene().plate("trajectory_plate").unwrap();
    let at = plate.to_base([0.05, -0.2], 0.0); // solid area
    let top = at[2];
    let tolerance = arm.params().contact_tolerance;
    for (noise, floor) in [(0.0, 0.0), (0.0001, 0.0), (0.0004, -tolerance)] {
        for depth in [0.0, 0.001, 0.003, 0.01, 0.03, 0.045] {
            let (lowest, kept, moved, end) = follow_a_hand_down_and_along(at, top, depth, noise);
            assert!(kept, "{depth} m below: follow ended or an error");
            assert!(
                lowest > floor,
                "{depth} m below, noise {noise}: the tip went {lowest} m into the plate"
            );
            assert!(
                (moved.y - 0.05).abs() < 2e-3 && moved.x.abs() < 2e-3,
                "{depth} m below: moved {moved:?}"
            );
            // on the surface, not held above it (the noise lifts the last target by up to 0.7 mm)
            assert!(
                end.z - top < 1e-3,
                "{depth} m below: ended {} m above",
                end.z - top
            );
        }
    }
}

/// Follows a hand that goes `drop` m straight down from where the tool stands over 1.5 s and
/// holds there 1.5 s (a target every 10 ms step), calling `each` with the status after every
/// step.
fn follow_straight_down(arm: &mut SimArm, drop: f64, mut each: impl FnMut(&RobotStatus)) {
    arm.command(Command::Follow).unwrap();
    let start = pos(arm);
    let q = arm.tcp_pose().rotation.coords;
    let quat = [q.x, q.y, q.z, q.w];
    for i in 0..300 {
        let u = (f64::from(i) / 150.0).min(1.0);
        arm.push_target(&Pose::new([start.x, start.y, start.z - drop * u], quat))
            .unwrap();
        arm.step(DT).unwrap();
        each(&arm.status());
    }
}

#[test]
fn a_followed_peg_still_goes_into_a_hole_it_fits() {
    // Targets are set down only where the tool would touch: the 15 mm peg over a 17 mm hole
    // follows the hand 15 mm down into it, clear of its walls.
    let mut arm = SimArm::farhand_default();
    let plate = arm.scene().plate("trajectory_plate").unwrap().clone();
    let hole = plate.cutout_centre("hole_17mm_2").unwrap();
    over(&mut arm, [hole[0], hole[1], hole[2] + 0.03]);
    let mut touched = false;
    follow_straight_down(&mut arm, 0.045, |st| touched |= st.flags.collision);
    assert!(!touched);
    assert!(
        (pos(&arm).z - (hole[2] - 0.015)).abs() < 1e-3,
        "{}",
        pos(&arm).z
    );
    assert!(arm.status().flags.following && arm.status().last_error.is_none());
}

#[test]
fn follow_tracks_a_streamed_semicircle() {
    let mut arm = SimArm::farhand_default();
    let plate = arm.scene().plate("trajectory_plate").unwrap().clone();
    let path = plate.track_in_base("semicircle", 0.02).unwrap();
    let rot = arm.tcp_pose().rotation;
    let q = rot.coords;
    let quat = [q.x, q.y, q.z, q.w];
    over(&mut arm, path[0]);
    arm.command(Command::Follow).unwrap();
    assert!(arm.status().flags.following);
    // 90 Hz targets along the arc (length ~0.31 m) over 4 s; the arm steps at 100 Hz
    let arc = |u: f64| {
        let c = plate.to_base([-0.03, 0.125], 0.02);
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * u;
        [c[0] + 0.1 * a.cos(), c[1] + 0.1 * a.sin(), c[2]]
    };
    let (mut t, mut next_target, mut worst) = (0.0f64, 0.0f64, 0.0f64);
    while t < 4.5 {
        if t >= next_target {
            let u = (next_target / 4.0).min(1.0);
            arm.push_target(&Pose::new(arc(u), quat)).unwrap();
            next_target += 1.0 / 90.0;
        }
        arm.step(DT).unwrap();
        t += DT;
        if t > 0.2 {
            // distance to the arc (centre-line radius 100 mm)
            let p = pos(&arm);
            let c = plate.to_base([-0.03, 0.125], 0.02);
            let r = ((p.x - c[0]).powi(2) + (p.y - c[1]).powi(2)).sqrt();
            worst = worst.max((r - 0.1).abs()).max((p.z - c[2]).abs());
        }
    }
    assert!(worst < 0.002, "left the arc by {:.2} mm", worst * 1e3);
    let end = arc(1.0);
    assert!((pos(&arm) - Vector3::from(end)).norm() < 1e-3);
    arm.command(Command::StopFollow).unwrap();
    assert_eq!(arm.status().activity, Activity::Idle);
    assert_eq!(
        arm.push_target(&Pose::new(end, quat)),
        Err(SimError::NotFollowing)
    );
}

#[test]
fn rotate_and_undo() {
    let mut arm = SimArm::farhand_default();
    let start = arm.tcp_pose();
    arm.command(Command::Rotate {
        axis: [0.0, 0.0, 1.0],
        angle: 0.5,
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    let now = arm.tcp_pose();
    assert!((now.rotation.angle_to(&start.rotation) - 0.5).abs() < 1e-4);
    assert!((now.translation.vector - start.translation.vector).norm() < 1e-4);
    arm.command(Command::MoveBy {
        delta: [0.05, 0.0, -0.05],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    arm.command(Command::Undo).unwrap();
    run_until_settled(&mut arm, 5.0);
    assert!((arm.tcp_pose().translation.vector - now.translation.vector).norm() < 1e-4);
    arm.command(Command::Undo).unwrap();
    run_until_settled(&mut arm, 5.0);
    assert!(arm.tcp_pose().rotation.angle_to(&start.rotation) < 1e-4);
    assert_eq!(arm.command(Command::Undo), Err(SimError::NothingToUndo));
}

#[test]
fn gripper_travels_in_realistic_time() {
    let mut arm = SimArm::farhand_default();
    assert!((arm.status().gripper.opening - 0.08).abs() < 1e-12);
    arm.command(Command::Gripper(GripperCommand::Close))
        .unwrap();
    run(&mut arm, 0.4);
    assert!((arm.status().gripper.opening - 0.04).abs() < 1e-6);
    run(&mut arm, 0.5);
    assert_eq!(arm.status().gripper.opening, 0.0);
    arm.command(Command::Gripper(GripperCommand::Half)).unwrap();
    run(&mut arm, 1.0);
    assert!((arm.status().gripper.opening - 0.04).abs() < 1e-9);
}

#[test]
fn status_serialises_with_ee_mm() {
    let arm = SimArm::farhand_default();
    let v = serde_json::to_value(arm.status()).unwrap();
    assert_eq!(v["ee_mm"].as_array().unwrap().len(), 3);
    assert_eq!(v["joints"].as_array().unwrap().len(), 6);
    let d = serde_json::to_value(Scene::trajectory_plate().drawings()).unwrap();
    assert_eq!(d[0]["cutouts"].as_array().unwrap().len(), 16);
}

#[derive(Debug, Clone)]
enum Op {
    Cmd(Command),
    Target([f64; 3]),
    Fresh(bool),
    Steps(usize),
}

fn op() -> impl Strategy<Value = Op> {
    let v = || -0.4..0.4f64;
    prop_oneof![
        (v(), v(), v()).prop_map(|(x, y, z)| Op::Cmd(Command::MoveBy { delta: [x, y, z] })),
        (v(), v(), v(), v()).prop_map(|(x, y, z, d)| Op::Cmd(Command::MoveAlong {
            direction: [x, y, z],
            distance: d
        })),
        (v(), v(), v(), -2.0..2.0f64).prop_map(|(x, y, z, a)| Op::Cmd(Command::Rotate {
            axis: [x, y, z],
            angle: a
        })),
        Just(Op::Cmd(Command::Follow)),
        Just(Op::Cmd(Command::StopFollow)),
        Just(Op::Cmd(Command::Pause)),
        Just(Op::Cmd(Command::Resume)),
        Just(Op::Cmd(Command::Stop)),
        Just(Op::Cmd(Command::Reset)),
        Just(Op::Cmd(Command::Home)),
        Just(Op::Cmd(Command::Undo)),
        Just(Op::Cmd(Command::Faster)),
        Just(Op::Cmd(Command::Slower)),
        (0.1..0.7f64, -0.4..0.4f64, -0.1..0.5f64).prop_map(|(x, y, z)| Op::Target([x, y, z])),
        any::<bool>().prop_map(Op::Fresh),
        (1..80usize).prop_map(Op::Steps),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Whatever the commands, joint positions, velocities and accelerations stay inside their
    /// limits and the TCP stays inside the workspace box.
    #[test]
    fn limits_never_exceeded(ops in proptest::collection::vec(op(), 1..40)) {
        let mut arm = SimArm::farhand_default();
        let model = arm.model().clone();
        let p = arm.params().clone();
        let down = arm.tcp_pose().rotation.coords;
        let quat = [down.x, down.y, down.z, down.w];
        let mut v_prev = arm.joint_velocities();
        for op in ops {
            let steps = match op {
                Op::Cmd(c) => { let _ = arm.command(c); 1 }
                Op::Target(t) => { let _ = arm.push_target(&Pose::new(t, quat)); 1 }
                Op::Fresh(f) => { arm.set_operator_fresh(f); 1 }
                Op::Steps(n) => n,
            };
            for _ in 0..steps {
                arm.step(DT).unwrap();
                let q = arm.joints();
                let v = arm.joint_velocities();
                let s = arm.status();
                for (i, j) in model.joints().iter().enumerate() {
                    prop_assert!(q[i] >= j.lower && q[i] <= j.upper, "joint {i} at {}", q[i]);
                    prop_assert!(v[i].abs() <= j.max_velocity + 1e-9, "joint {i} speed {}", v[i]);
                    let a = (v[i] - v_prev[i]).abs() / DT;
                    let a_max = if s.flags.holding || s.flags.protective_stop {
                        p.stop_deceleration.max(j.max_acceleration)
                    } else {
                        j.max_acceleration
                    };
                    prop_assert!(a <= a_max + 1e-6, "joint {i} accel {a} > {a_max}");
                }
                let tcp = arm.tcp_pose().translation.vector;
                prop_assert!(p.workspace.contains(&tcp, 1e-4), "TCP {tcp} left the box");
                v_prev = v;
            }
        }
    }
}

/// The arm on the shapes plate holding the paper's triangle 20 mm above its cut-out, turned
/// `turn` about the vertical (the home orientation has TCP x along base -x: half a turn lines
/// the triangle up); and the cut-out's centre on the plate's top.
fn triangle_over_its_cutout(turn: f64) -> (SimArm, [f64; 3]) {
    use farhand_robot::scene::CutoutShape;
    let mut arm = SimArm::farhand_default();
    arm.set_scene(Scene::shapes_plate());
    let tri = CutoutShape::Triangle { circumradius: 0.05 };
    arm.set_tool(farhand_robot::ToolGeometry::holding(tri, 0.008).unwrap());
    let hole = arm.scene().plates()[0].cutout_centre("triangle").unwrap();
    over(&mut arm, [hole[0], hole[1], hole[2] + 0.02]);
    arm.command(Command::Rotate {
        axis: [0.0, 0.0, 1.0],
        angle: turn,
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
    (arm, hole)
}

#[test]
fn shaped_object_goes_in_only_when_turned_to_match() {
    // (before: the mismatched one was accepted and protective-stopped on the plate; now it is
    // refused before it moves)
    for (turn, fits) in [
        (std::f64::consts::PI, true),
        (std::f64::consts::PI + 0.5, false),
    ] {
        let (mut arm, hole) = triangle_over_its_cutout(turn);
        let before = pos(&arm);
        let r = arm.command(Command::MoveBy {
            delta: [0.0, 0.0, -0.025],
        });
        run(&mut arm, 2.0);
        let s = arm.status();
        assert!(!s.flags.protective_stop, "turn {turn}: {:?}", s.last_error);
        if fits {
            assert!(r.is_ok(), "{r:?}");
            assert!((pos(&arm).z - (hole[2] - 0.005)).abs() < 1e-3);
        } else {
            assert!(
                matches!(&r, Err(SimError::Unreachable { reason, .. })
                    if reason == "the held object would hit the shapes plate"),
                "{r:?}"
            );
            assert_eq!(pos(&arm), before);
        }
    }
}

#[test]
fn a_followed_shape_goes_in_turned_to_match_and_rests_on_the_plate_otherwise() {
    // The follow counterpart of the test above: the hand takes the held triangle 10 mm below
    // the plate's top; turned to match its cut-out it goes in, turned 0.5 rad off it is set
    // down on the surface beside it (before: a protective stop that ended follow mode)
    for (turn, end_below) in [
        (std::f64::consts::PI, 0.010),
        (
            std::f64::consts::PI + 0.5,
            -farhand_robot::FOLLOW_STANDOFF_M,
        ),
    ] {
        let (mut arm, hole) = triangle_over_its_cutout(turn);
        let mut touched = false;
        follow_straight_down(&mut arm, 0.03, |st| {
            touched |= st.flags.collision;
            assert!(
                st.flags.following && !st.flags.protective_stop && st.last_error.is_none(),
                "turn {turn}: {st:?}"
            );
        });
        assert!(!touched, "turn {turn}");
        let below = hole[2] - pos(&arm).z;
        assert!(
            (below - end_below).abs() < 1e-4,
            "turn {turn}: {below} m below the top"
        );
    }
}

/// Moves given while the arm is still moving compose with the planned goal, whatever the
/// timing: the arm ends at the start plus the sum of the moves.
#[test]
fn back_to_back_moves_end_at_their_sum() {
    use farhand_robot::{Command, SimArm};
    let moves: [[f64; 3]; 12] = [
        [0.0, 0.01, 0.0],
        [0.0, 0.0, 0.02],
        [0.01, 0.0, 0.0],
        [0.0, -0.01, 0.0],
        [0.0, 0.03, 0.0],
        [0.0, 0.0, -0.01],
        [-0.02, 0.0, 0.0],
        [0.0, 0.0, 0.01],
        [0.02, 0.0, 0.0],
        [0.0, 0.01, 0.0],
        [0.0, 0.0, -0.01],
        [0.0, -0.01, 0.0],
    ];
    let mut worst: f64 = 0.0;
    for gap in 0..40usize {
        let mut arm = SimArm::farhand_default();
        let dt = arm.params().control_period();
        let p0 = arm.status().ee.position;
        for (k, d) in moves.iter().enumerate() {
            arm.command(Command::MoveBy { delta: *d }).unwrap();
            // Steps between commands: 0..gap in a pattern, some back to back.
            for _ in 0..((k * 7 + gap) % (gap + 1)) {
                arm.step(dt).unwrap();
            }
        }
        for _ in 0..4000 {
            arm.step(dt).unwrap();
        }
        let p = arm.status().ee.position;
        let want: Vec<f64> = (0..3)
            .map(|i| p0[i] + moves.iter().map(|m| m[i]).sum::<f64>())
            .collect();
        let err = (0..3).map(|i| (p[i] - want[i]).abs()).fold(0.0, f64::max);
        assert!(
            err < 1e-4,
            "gap {gap}: ended {err:.4} m from the sum ({p:?} vs {want:?}), last error {:?}",
            arm.status().last_error
        );
        worst = worst.max(err);
    }
    assert!(worst < 1e-4);
}

/// Targets that arrive late and all at once (a stalled link or task delivering a burst) are
/// walked through in order: the arm stays on the operator's path while it catches up instead of
/// cutting across to the newest target, and its joints slow down together instead of bending the
/// path when they saturate.
#[test]
fn follow_keeps_to_the_path_when_targets_arrive_in_bursts() {
    for stall in [0.0, 0.05, 0.1, 0.2, 0.5] {
        let mut arm = SimArm::farhand_default();
        let plate = arm.scene().plate("trajectory_plate").unwrap().clone();
        let path = plate.track_in_base("semicircle", 0.02).unwrap();
        let q = arm.tcp_pose().rotation.coords;
        let quat = [q.x, q.y, q.z, q.w];
        over(&mut arm, path[0]);
        arm.command(Command::Follow).unwrap();
        let c = plate.to_base([-0.03, 0.125], 0.02);
        let arc = |u: f64| {
            let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * u;
            [c[0] + 0.1 * a.cos(), c[1] + 0.1 * a.sin(), c[2]]
        };
        // 90 Hz targets along the arc over 3 s; nothing is delivered for `stall` seconds after
        // t = 1 s and after t = 2 s, then everything held back arrives in one control period.
        let (mut t, mut next_target, mut worst) = (0.0f64, 0.0f64, 0.0f64);
        let mut held_back = Vec::new();
        while t < 3.6 {
            while next_target <= t {
                held_back.push(arc((next_target / 3.0).min(1.0)));
                next_target += 1.0 / 90.0;
            }
            let stalled = [1.0, 2.0].iter().any(|s| t > *s && t < s + stall);
            if !stalled {
                for p in held_back.drain(..) {
                    arm.push_target(&Pose::new(p, quat)).unwrap();
                }
            }
            arm.step(DT).unwrap();
            t += DT;
            if t > 0.2 {
                let p = pos(&arm);
                let r = ((p.x - c[0]).powi(2) + (p.y - c[1]).powi(2)).sqrt();
                worst = worst.max(((r - 0.1).powi(2) + (p.z - c[2]).powi(2)).sqrt());
            }
        }
        assert!(
            worst < 0.002,
            "stalls of {stall} s: left the arc by {:.2} mm",
            worst * 1e3
        );
        assert!((pos(&arm) - Vector3::from(arc(1.0))).norm() < 1e-3);
    }
}

/// When the streamed hand stops, the arm stops where it stopped: it does not run past the
/// last target (an overshoot there carries the tool beyond where the operator halted, toward
/// whatever made them halt). Streams at 90 Hz along a straight line at 0.05-0.3 m/s, then
/// holds; also after a late burst (a 300 ms stall, then the stalled targets at once).
#[test]
fn follow_stops_at_the_last_target_without_overshoot() {
    let mut runs = Vec::new();
    for (speed, stall) in [
        (0.05, false),
        (0.1, false),
        (0.2, false),
        (0.3, false),
        (0.1, true),
    ] {
        let mut arm = SimArm::farhand_default();
        let rot = arm.tcp_pose().rotation;
        let q = rot.coords;
        let quat = [q.x, q.y, q.z, q.w];
        let start = pos(&arm);
        arm.command(Command::Follow).unwrap();
        let dir = Vector3::new(0.0, 1.0, 0.0);
        let len = 0.12;
        let stop = start + dir * len;
        let moving = len / speed;
        let (mut t, mut next, mut beyond) = (0.0f64, 0.0f64, f64::NEG_INFINITY);
        let mut held: Vec<Vector3<f64>> = Vec::new();
        let mut lag = 0.0f64;
        while t < moving + 2.0 {
            while t >= next {
                let p = start + dir * (speed * next).min(len);
                let stalled = stall && next > 0.3 * moving && next < 0.3 * moving + 0.3;
                if stalled {
                    held.push(p);
                } else {
                    for h in held.drain(..) {
                        arm.push_target(&Pose::new([h.x, h.y, h.z], quat)).unwrap();
                    }
                    arm.push_target(&Pose::new([p.x, p.y, p.z], quat)).unwrap();
                }
                next += 1.0 / 90.0;
            }
            arm.step(DT).unwrap();
            t += DT;
            beyond = beyond.max((pos(&arm) - stop).dot(&dir));
            if !stall && t > 0.4 * moving && t < 0.9 * moving {
                lag = lag.max(speed * t - (pos(&arm) - start).dot(&dir));
            }
        }
        assert!(
            (pos(&arm) - stop).norm() < 1e-3,
            "{speed} m/s: ends off the stop"
        );
        runs.push((speed, stall, beyond));
        if !stall {
            println!(
                "{speed} m/s: the tool trails the hand by up to {:.1} mm",
                lag * 1e3
            );
        }
    }
    let text: Vec<String> = runs
        .iter()
        .map(|(v, s, b)| {
            format!(
                "{v} m/s{}: {:.2} mm",
                if *s { " stalled" } else { "" },
                b * 1e3
            )
        })
        .collect();
    println!("past the last target: {}", text.join(", "));
    assert!(
        runs.iter().all(|r| r.2 < 1e-3),
        "ran past the last target: {}",
        text.join(", ")
    );
}

#[test]
fn the_fingers_stand_while_stopped_or_paused() {
    // Emergency stop: the fingers stop where they are and do not go on after the reset.
    let mut arm = SimArm::farhand_default();
    arm.command(Command::Gripper(GripperCommand::Close))
        .unwrap();
    run(&mut arm, 0.1);
    arm.command(Command::Stop).unwrap();
    let at = arm.status().gripper.opening;
    assert!(at > 0.01 && at < 0.079, "{at}");
    run(&mut arm, 1.0);
    assert_eq!(arm.status().gripper.opening, at);
    arm.command(Command::Reset).unwrap();
    run(&mut arm, 1.0);
    assert_eq!(arm.status().gripper.opening, at);
    // Pause: they stand, and go on to the target on resume.
    arm.command(Command::Gripper(GripperCommand::Open)).unwrap();
    run(&mut arm, 0.1);
    arm.command(Command::Pause).unwrap();
    let at = arm.status().gripper.opening;
    run(&mut arm, 1.0);
    assert_eq!(arm.status().gripper.opening, at);
    arm.command(Command::Resume).unwrap();
    run(&mut arm, 1.0);
    assert!((arm.status().gripper.opening - 0.08).abs() < 1e-9);
    // A stale operator stream does not hold them: a gripper command is its own instruction.
    arm.set_operator_fresh(false);
    arm.command(Command::Gripper(GripperCommand::Close))
        .unwrap();
    run(&mut arm, 1.0);
    assert_eq!(arm.status().gripper.opening, 0.0);
}

/// The tool's largest acceleration over the steps it is shown, from its positions.
struct AccelMeter {
    prev: Vector3<f64>,
    v_prev: Option<Vector3<f64>>,
    worst: f64,
}

impl AccelMeter {
    fn new(arm: &SimArm) -> Self {
        AccelMeter {
            prev: pos(arm),
            v_prev: None,
            worst: 0.0,
        }
    }

    /// After one step of `DT`.
    fn step(&mut self, arm: &SimArm) {
        let p = pos(arm);
        let v = (p - self.prev) / DT;
        if let Some(vp) = self.v_prev {
            self.worst = self.worst.max((v - vp).norm() / DT);
        }
        self.v_prev = Some(v);
        self.prev = p;
    }
}

#[test]
fn slowing_down_in_mid_move_keeps_to_the_acceleration_limit() {
    for slower in [Command::Slower, Command::SetSpeed(0.05)] {
        let mut arm = SimArm::farhand_default();
        let limit = arm.params().max_linear_acceleration;
        arm.command(Command::SetSpeed(1.0)).unwrap();
        arm.command(Command::MoveBy {
            delta: [0.0, 0.25, 0.0],
        })
        .unwrap();
        let start = pos(&arm);
        let mut meter = AccelMeter::new(&arm);
        let mut steps = 0;
        while !arm.is_settled() {
            if steps == 50 {
                arm.command(slower.clone()).unwrap();
            }
            arm.step(DT).unwrap();
            steps += 1;
            meter.step(&arm);
            assert!(steps < 5000, "not settled");
        }
        let worst = meter.worst;
        assert!(
            worst <= limit * 1.05,
            "{slower:?}: {worst} m/s^2 against a limit of {limit}"
        );
        assert!((pos(&arm).y - start.y - 0.25).abs() < 1e-4);
    }
}

#[test]
fn an_arm_that_keeps_no_undo_moves_and_has_nothing_to_undo() {
    let params = SimParams {
        undo_depth: 0,
        ..SimParams::default()
    };
    let mut arm = SimArm::new(ArmModel::farhand_arm(), Scene::empty(), params).unwrap();
    arm.command(Command::MoveBy {
        delta: [0.0, 0.02, 0.0],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    assert_eq!(arm.command(Command::Undo), Err(SimError::NothingToUndo));
}

#[test]
fn slowing_down_while_following_keeps_to_the_acceleration_limit() {
    let mut arm = SimArm::farhand_default();
    let limit = arm.params().max_linear_acceleration;
    arm.command(Command::SetSpeed(1.0)).unwrap();
    let start = pos(&arm);
    let q = arm.tcp_pose().rotation.coords;
    let quat = [q.x, q.y, q.z, q.w];
    arm.command(Command::Follow).unwrap();
    // A hand moving 0.3 m/s along +y, targets at 90 Hz; the speed drops to 5 % after 0.5 s.
    let (mut t, mut next) = (0.0f64, 0.0f64);
    let mut meter = AccelMeter::new(&arm);
    while t < 1.5 {
        if t >= next {
            let y = 0.3 * next.min(0.8);
            arm.push_target(&Pose::new([start.x, start.y + y, start.z], quat))
                .unwrap();
            next += 1.0 / 90.0;
        }
        if (t - 0.5).abs() < DT / 2.0 {
            arm.command(Command::SetSpeed(0.05)).unwrap();
        }
        arm.step(DT).unwrap();
        t += DT;
        meter.step(&arm);
    }
    let worst = meter.worst;
    assert!(
        worst <= limit * 1.05,
        "{worst} m/s^2 against a limit of {limit}"
    );
}

fn quat_of(arm: &SimArm) -> [f64; 4] {
    let c = arm.tcp_pose().rotation.coords;
    [c.x, c.y, c.z, c.w]
}

/// Steps the arm once and returns the tool's speed over the step (m/s).
fn step_speed(arm: &mut SimArm) -> f64 {
    let before = pos(arm);
    arm.step(DT).unwrap();
    (pos(arm) - before).norm() / DT
}

#[test]
fn follow_turns_back_where_the_hand_did_and_keeps_to_the_speed_limit() {
    let limit = SimParams::default().max_linear_speed;
    // the hand at the speed limit along +y for 0.4 s (200 mm), then straight back
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    let (s, q) = (pos(&arm), quat_of(&arm));
    arm.command(Command::Follow).unwrap();
    let (mut y, mut furthest, mut top) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..120 {
        y += if k < 40 { 0.005 } else { -0.005 };
        arm.push_target(&Pose::new([s.x, s.y + y, s.z], q)).unwrap();
        top = top.max(step_speed(&mut arm));
        furthest = furthest.max(pos(&arm).y - s.y);
    }
    // (before: 227 mm, 0.76 m/s)
    assert!(furthest < 0.2 + 1e-3, "ran to {:.1} mm", furthest * 1e3);
    assert!(top <= limit * 1.01, "{top:.3} m/s");

    // a burst of 30 targets (150 mm) at once, later a burst straight back
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    arm.command(Command::Follow).unwrap();
    for k in 1..=30 {
        let p = [s.x, s.y + 0.005 * k as f64, s.z];
        arm.push_target(&Pose::new(p, q)).unwrap();
    }
    run(&mut arm, 0.25);
    for k in (0..30).rev() {
        let p = [s.x, s.y + 0.005 * k as f64, s.z];
        arm.push_target(&Pose::new(p, q)).unwrap();
    }
    let (mut furthest, mut top) = (0.0f64, 0.0f64);
    for _ in 0..300 {
        top = top.max(step_speed(&mut arm));
        furthest = furthest.max(pos(&arm).y - s.y);
    }
    // (before: 180 mm)
    assert!(furthest < 0.15 + 1e-3, "ran to {:.1} mm", furthest * 1e3);
    assert!(top <= limit * 1.01, "{top:.3} m/s");
    assert!((pos(&arm) - s).norm() < 1e-3, "did not come back");

    // a right-angled corner at the speed limit
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    arm.command(Command::Follow).unwrap();
    let mut past = 0.0f64;
    for k in 0..180 {
        let p = if k < 40 {
            [s.x, s.y + 0.005 * k as f64, s.z]
        } else {
            [s.x + 0.004 * (k.min(80) - 40) as f64, s.y + 0.2, s.z]
        };
        arm.push_target(&Pose::new(p, q)).unwrap();
        arm.step(DT).unwrap();
        past = past.max(pos(&arm).y - (s.y + 0.2));
    }
    // (before: 34 mm)
    assert!(past < 1e-3, "{:.2} mm past the corner", past * 1e3);
}

#[test]
fn a_hand_that_turns_back_just_above_the_plate_does_not_take_the_tool_into_it() {
    let down = tool_down(0.0, 0.0).coords;
    let q = [down.x, down.y, down.z, down.w];
    for speed in [0.2, 0.35, 0.5] {
        let mut arm = SimArm::farhand_default();
        arm.command(Command::SetSpeed(1.0)).unwrap();
        arm.command(Command::MoveTo {
            pose: Pose::new([0.5, -0.1, 0.3], q),
        })
        .unwrap();
        run_until_settled(&mut arm, 10.0);
        arm.command(Command::Follow).unwrap();
        // down to 15 mm above the plate's top (z 50 mm) and straight back up
        let turn = 0.065;
        let (mut z, mut dir, mut lowest) = (0.3f64, -1.0, f64::INFINITY);
        for _ in 0..200 {
            z = (z + dir * speed * DT).min(0.3);
            if z <= turn {
                z = turn;
                dir = 1.0;
            }
            arm.push_target(&Pose::new([0.5, -0.1, z], q)).unwrap();
            arm.step(DT).unwrap();
            lowest = lowest.min(pos(&arm).z);
        }
        let st = arm.status();
        // (before: 13 mm below the hand at 0.35 m/s; at 0.5 m/s a protective stop)
        assert!(
            st.flags.following && st.last_error.is_none(),
            "{speed} m/s: {st:?}"
        );
        assert!(
            lowest > turn - 1e-3,
            "{speed} m/s: {:.1} mm below the hand",
            (turn - lowest) * 1e3
        );
    }
}

#[test]
fn relative_rotations_turn_the_way_asked_and_add_up() {
    for (angle, gap, total) in [
        (120.0f64, 0.05, 240.0f64),
        (170.0, 0.05, 340.0),
        (100.0, 0.3, 200.0),
    ] {
        let mut arm = SimArm::farhand_default();
        let z = arm.tcp_pose().rotation * Vector3::z();
        let j6 = arm.joints()[5];
        let rotate = Command::Rotate {
            axis: [z.x, z.y, z.z],
            angle: angle.to_radians(),
        };
        arm.command(rotate.clone()).unwrap();
        run(&mut arm, gap);
        arm.command(rotate).unwrap();
        let mut back = 0.0f64;
        let mut last = arm.joints()[5];
        for _ in 0..1000 {
            arm.step(DT).unwrap();
            back = back.max(last - arm.joints()[5]);
            last = arm.joints()[5];
        }
        let turned = (arm.joints()[5] - j6).to_degrees();
        // (before: 2 x 170 ended at -20 degrees, 2 x 120 at -120)
        assert!((turned - total).abs() < 0.5, "{angle} twice: {turned:.1}");
        assert!(back < 1e-6, "{angle} twice: turned back {back}");
    }
    // one turn of more than half a turn goes the way asked
    let mut arm = SimArm::farhand_default();
    let z = arm.tcp_pose().rotation * Vector3::z();
    let j6 = arm.joints()[5];
    arm.command(Command::Rotate {
        axis: [z.x, z.y, z.z],
        angle: -250f64.to_radians(),
    })
    .unwrap();
    run(&mut arm, 12.0);
    let turned = (arm.joints()[5] - j6).to_degrees();
    assert!((turned + 250.0).abs() < 0.5, "{turned:.1}");
    // more than one full turn is refused
    let err = arm
        .command(Command::Rotate {
            axis: [0.0, 0.0, 1.0],
            angle: 1e300,
        })
        .unwrap_err();
    assert!(err.to_string().contains("full turn"), "{err}");
    // a huge but finite direction still has one
    let before = pos(&arm);
    arm.command(Command::MoveAlong {
        direction: [0.0, 1e300, 0.0],
        distance: 0.01,
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
    assert!((pos(&arm) - before - Vector3::new(0.0, 0.01, 0.0)).norm() < 1e-4);
}

#[test]
fn follow_waits_at_the_edge_of_reach_then_goes_on_and_clears_the_error() {
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    let (s, q) = (pos(&arm), quat_of(&arm));
    arm.command(Command::Follow).unwrap();
    // the hand along +y with the tool turned horizontal toward the base: out of reach soon
    let bad =
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2)
            .coords;
    let mut top = 0.0f64;
    let mut stuck = false;
    for k in 0..150 {
        let p = [s.x, s.y + 0.002 * k as f64, s.z];
        arm.push_target(&Pose::new(p, [bad.x, bad.y, bad.z, bad.w]))
            .unwrap();
        top = top.max(step_speed(&mut arm));
        stuck |= arm.status().last_error.is_some();
    }
    assert!(stuck, "the pose was expected out of reach");
    // then a pose in reach elsewhere: the arm goes there, within the speed limit
    let goal = s + Vector3::new(0.1, -0.1, -0.1);
    for _ in 0..300 {
        arm.push_target(&Pose::new([goal.x, goal.y, goal.z], q))
            .unwrap();
        top = top.max(step_speed(&mut arm));
    }
    let st = arm.status();
    // (before: still 70 mm away after 3 s, at up to 0.85 m/s, the error never cleared)
    assert!((pos(&arm) - goal).norm() < 1e-3, "{st:?}");
    assert!(st.last_error.is_none() && st.flags.following, "{st:?}");
    assert!(top <= SimParams::default().max_linear_speed * 1.01, "{top}");
}

#[test]
fn a_tool_tilted_down_into_the_table_is_stopped_before_it() {
    // following from above the table beside the plate, the hand tilts the tool 80 degrees and
    // lowers it to 2 mm: the gripper body would go 14.6 mm into the table (before the body
    // checks: accepted; then a protective stop that ended follow mode); the arm waits short of
    // the table, still following, and goes on when the hand lifts
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    let down = tool_down(0.0, 0.0).coords;
    arm.command(Command::MoveTo {
        pose: Pose::new([0.25, 0.27, 0.05], [down.x, down.y, down.z, down.w]),
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
    arm.command(Command::Follow).unwrap();
    let start = arm.tcp_pose();
    let mut lowest = f64::INFINITY;
    let mut refused = None;
    let hand = |u: f64| {
        let rot = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -1.4 * u)
            * start.rotation;
        let p = start.translation.vector + Vector3::new(0.0, 0.0, -0.048 * u);
        let c = rot.coords;
        Pose::new([p.x, p.y, p.z], [c.x, c.y, c.z, c.w])
    };
    for k in 0..=700 {
        // down and tilted over 3 s, held 1 s, then back up over 3 s
        let u = if k <= 400 {
            (k as f64 / 300.0).min(1.0)
        } else {
            1.0 - (k - 400) as f64 / 300.0
        };
        arm.push_target(&hand(u)).unwrap();
        arm.step(DT).unwrap();
        let st = arm.status();
        assert!(!st.flags.protective_stop, "{st:?}");
        if let Some(SimError::Unreachable { reason, .. }) = st.last_error {
            refused.get_or_insert(reason);
        }
        let tcp = arm.tcp_pose();
        for sx in [-0.04, 0.04] {
            for sy in [-0.025, 0.025] {
                for sz in [-0.11, -0.05] {
                    lowest = lowest.min((tcp * nalgebra::Point3::new(sx, sy, sz)).z);
                }
            }
        }
    }
    assert!(
        lowest > -1e-3,
        "the gripper went {:.1} mm into the table",
        -lowest * 1e3
    );
    let reason = refused.expect("the tilt refused");
    assert!(reason.contains("would hit the table"), "{reason}");
    // back where it started, following, the error gone
    let st = arm.status();
    assert!(st.flags.following && st.last_error.is_none(), "{st:?}");
    assert!(
        (pos(&arm) - start.translation.vector).norm() < 1e-3,
        "{st:?}"
    );
}

#[test]
fn the_arm_links_are_kept_out_of_the_table_and_the_plate() {
    // random configurations that put the tool in the box clear of the plate: the body finds
    // those with a link in the table or the plate (before: nothing looked at the links)
    let model = ArmModel::farhand_arm();
    let body = farhand_robot::body::ArmBody::of(&model);
    let scene = Scene::trajectory_plate();
    let tool = farhand_robot::ToolGeometry::default();
    let ws = SimParams::default().workspace;
    let mut seed = 7u64;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut checked, mut found) = (0, 0);
    for _ in 0..50_000 {
        let mut q = [0.0; 6];
        for (i, j) in model.joints().iter().enumerate() {
            q[i] = j.lower + (j.upper - j.lower) * rnd();
        }
        let tcp = model.fk(&q);
        if !ws.contains(&tcp.translation.vector, 0.0) || !scene.contacts(&tool, &tcp).is_empty() {
            continue;
        }
        checked += 1;
        // the lowest point of every link's visual, sampled on its axis (radius 4 cm or more)
        let poses = model.link_poses(&q);
        let low = poses
            .iter()
            .skip(2)
            .map(|p| p.translation.z)
            .fold(f64::INFINITY, f64::min);
        let hit = body.deepest(&model, &q, &tcp, &tool, &scene);
        if low < 0.0 {
            assert!(
                hit.is_some(),
                "a link frame at z {low:.3} m and no collision: {q:?}"
            );
        }
        found += usize::from(hit.is_some());
    }
    assert!(checked > 500 && found > 0, "{found} of {checked}");
    // and the robot's own working poses touch nothing: home, and the tool down over the
    // plate's corners and centre at its top
    let arm = SimArm::farhand_default();
    let solver = IkSolver::default();
    for (x, y) in [(0.3, -0.1), (0.5, -0.1), (0.3, 0.1), (0.5, 0.1), (0.4, 0.0)] {
        let goal = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, 0.06),
            tool_down(0.0, 0.0),
        );
        let s = solver
            .solve(&model, &goal, &SimParams::default().home)
            .unwrap();
        let c = body.deepest(&model, &s.joints, &goal, &tool, arm.scene());
        assert_eq!(c, None, "over ({x}, {y})");
    }
}

/// A small xorshift for the tests below (deterministic).
struct Xs(u64);
impl Xs {
    fn u(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn g(&mut self) -> f64 {
        let (a, b) = (self.u().max(1e-12), self.u());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// A hand's path: where it is at a time (s).
type Hand = dyn Fn(f64) -> Vector3<f64>;

/// Follows `hand` (90 Hz targets with `sigma` of noise per axis) until it stops at `t_move`;
/// how far behind the tool is then, and how long after it arrives within 2 mm.
fn follow_noisy(hand: &Hand, t_move: f64, sigma: f64) -> (f64, f64) {
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    let d = tool_down(0.0, 0.0).coords;
    let q = [d.x, d.y, d.z, d.w];
    let c = hand(0.0);
    arm.command(Command::MoveTo {
        pose: Pose::new([c.x, c.y, c.z], q),
    })
    .unwrap();
    run_until_settled(&mut arm, 20.0);
    arm.command(Command::Follow).unwrap();
    let mut rng = Xs(5);
    let (mut next, mut arrive, mut at_stop) = (0.0, f64::INFINITY, None);
    for k in 0..((t_move + 3.0) / DT) as usize {
        let t = k as f64 * DT;
        while next <= t {
            let p = hand(next) + Vector3::new(rng.g(), rng.g(), rng.g()) * sigma;
            arm.push_target(&Pose::new([p.x, p.y, p.z], q)).unwrap();
            next += 1.0 / 90.0;
        }
        arm.step(DT).unwrap();
        let e = (pos(&arm) - hand(t_move)).norm();
        if t >= t_move && at_stop.is_none() {
            at_stop = Some(e);
        }
        if t >= t_move && arrive.is_infinite() && e < 2e-3 {
            arrive = t - t_move;
        }
    }
    (at_stop.unwrap(), arrive)
}

#[test]
fn a_noisy_hand_is_followed_about_as_closely_as_a_clean_one() {
    // 90 Hz targets with the tracker's 0.4 mm of noise: noise is no corner (the first corner
    // rule made one of every target: 10 cm/s along a semicircle, 151 mm behind when the hand
    // stopped and there 2.9 s later, against 36 mm and 0.9 s before the rule)
    let c = Vector3::new(0.42, 0.0, 0.2);
    let line = move |t: f64| c + Vector3::new(0.0, 0.1 * t.min(1.5), 0.0);
    let arc = |v: f64| {
        let t_move = std::f64::consts::PI * 0.1 / v;
        let f = move |t: f64| {
            let a = v * t.min(t_move) / 0.1;
            c + Vector3::new(0.1 * a.sin(), -0.1 * a.cos(), 0.0)
        };
        (f, t_move)
    };
    let (slow, t_slow) = arc(0.1);
    let (fast, t_fast) = arc(0.3);
    let cases: [(&str, &Hand, f64); 3] = [
        ("line 0.1 m/s", &line, 1.5),
        ("semicircle 0.1 m/s", &slow, t_slow),
        ("semicircle 0.3 m/s", &fast, t_fast),
    ];
    for (name, hand, t_move) in cases {
        let (clean_lag, clean_arrive) = follow_noisy(hand, t_move, 0.0);
        let (lag, arrive) = follow_noisy(hand, t_move, 0.0004);
        assert!(
            lag < clean_lag + 0.06 && arrive < clean_arrive + 0.6,
            "{name}: with noise {:.0} mm behind, there after {arrive:.2} s; clean {:.0} mm, {clean_arrive:.2} s",
            lag * 1e3,
            clean_lag * 1e3
        );
    }
}

#[test]
fn a_slow_noisy_hand_is_followed_without_falling_behind() {
    // A hand slow enough that the tracker's noise (0.4 mm) is larger than its step from one
    // 90 Hz sample to the next (0.28 mm at 25 mm/s): the received path zigzags, three times as
    // long as the hand's. The setpoint took the step's displacement for its speed along that
    // path and fell behind: at 25 mm/s 18.6 mm behind when the hand stopped, there 0.88 s
    // later (now 0.9 mm, at once; clean 0.3 mm).
    let c = Vector3::new(0.42, 0.0, 0.2);
    for v in [0.025, 0.05] {
        let line = move |t: f64| c + Vector3::new(0.0, v * t.min(2.0), 0.0);
        let (clean_lag, clean_arrive) = follow_noisy(&line, 2.0, 0.0);
        let (lag, arrive) = follow_noisy(&line, 2.0, 0.0004);
        assert!(
            lag < clean_lag + 0.005 && arrive < clean_arrive + 0.2,
            "{v} m/s: with noise {:.1} mm behind, there after {arrive:.2} s; clean {:.1} mm, {clean_arrive:.2} s",
            lag * 1e3,
            clean_lag * 1e3
        );
    }
}

#[test]
fn the_tool_speed_cap_never_takes_a_joint_past_its_acceleration_limit() {
    // random targets while following, some with the speed lowered on the way (the cap had
    // scaled braking joints down by up to 2x their acceleration limit)
    let ws = SimParams::default().workspace;
    let mut rng = Xs(99);
    let mut worst = 0.0f64;
    for ep in 0..30 {
        let mut arm = SimArm::farhand_default();
        arm.command(Command::SetSpeed(if ep % 2 == 0 { 1.0 } else { 0.5 }))
            .unwrap();
        arm.command(Command::Follow).unwrap();
        let joints = arm.model().joints().to_vec();
        let mut vp = arm.joint_velocities();
        let mut next = 0.0;
        for k in 0..600 {
            let t = k as f64 * DT;
            if t >= next {
                let p = [
                    ws.min[0] + 0.05 + rng.u() * (ws.max[0] - ws.min[0] - 0.1),
                    ws.min[1] + 0.05 + rng.u() * (ws.max[1] - ws.min[1] - 0.1),
                    0.1 + rng.u() * 0.25,
                ];
                let r = tool_down((rng.u() - 0.5) * 6.0, (rng.u() - 0.5) * 1.2).coords;
                let _ = arm.push_target(&Pose::new(p, [r.x, r.y, r.z, r.w]));
                next = t + 0.05 + rng.u() * 0.4;
            }
            if k % 97 == 50 && ep % 3 == 0 {
                arm.command(Command::Slower).unwrap();
            }
            arm.step(DT).unwrap();
            let st = arm.status();
            let v = arm.joint_velocities();
            if !st.flags.holding {
                for i in 0..6 {
                    worst = worst.max(((v[i] - vp[i]) / DT).abs() / joints[i].max_acceleration);
                }
            }
            vp = v;
            if st.flags.protective_stop {
                break;
            }
        }
    }
    assert!(
        worst <= 1.0 + 1e-6,
        "a joint at {worst:.2}x its acceleration limit"
    );
}

#[test]
fn undo_turns_a_rotation_back_the_way_it_went_and_absolute_goals_turn_the_short_way() {
    let z_of = |arm: &SimArm| {
        let z = arm.tcp_pose().rotation * Vector3::z();
        [z.x, z.y, z.z]
    };
    // 270 degrees, then undo: back to where joint 6 was (before: refused as a change of
    // arm configuration)
    let mut arm = SimArm::farhand_default();
    let j6 = arm.joints()[5];
    let axis = z_of(&arm);
    arm.command(Command::Rotate {
        axis,
        angle: 270f64.to_radians(),
    })
    .unwrap();
    run_until_settled(&mut arm, 20.0);
    arm.command(Command::Undo).unwrap();
    run_until_settled(&mut arm, 20.0);
    assert!((arm.joints()[5] - j6).abs() < 1e-3, "{}", arm.joints()[5]);
    // a MoveTo the start pose 10 degrees into a 200 degree turn goes back those 10 degrees,
    // not on round (before: it inherited the turn and went 350 degrees)
    let mut arm = SimArm::farhand_default();
    let start = arm.tcp_pose();
    let c = start.rotation.coords;
    let start_pose = Pose::new(
        [
            start.translation.x,
            start.translation.y,
            start.translation.z,
        ],
        [c.x, c.y, c.z, c.w],
    );
    arm.command(Command::Rotate {
        axis: z_of(&arm),
        angle: 200f64.to_radians(),
    })
    .unwrap();
    run(&mut arm, 0.3);
    let mid = arm.joints()[5];
    arm.command(Command::MoveTo { pose: start_pose }).unwrap();
    let mut far = 0.0f64;
    for _ in 0..2000 {
        arm.step(DT).unwrap();
        far = far.max((arm.joints()[5] - j6).abs());
    }
    assert!(far <= (mid - j6).abs() + 0.05, "went {far} rad round");
    assert!((arm.joints()[5] - j6).abs() < 1e-3);
    // a full turn is refused with that reason (the wrist cannot make one from its middle)
    let err = arm
        .command(Command::Rotate {
            axis: [0.0, 0.0, 1.0],
            angle: std::f64::consts::TAU,
        })
        .unwrap_err();
    assert!(err.to_string().contains("full turn"), "{err}");
}

/// How deep the arm is in itself (m, 0: clear).
fn self_depth(arm: &SimArm) -> f64 {
    let body = farhand_robot::body::ArmBody::of(arm.model());
    body.self_contact(
        arm.model(),
        &arm.joints(),
        &arm.tcp_pose(),
        &arm.params().tool,
        0.0,
    )
    .map_or(0.0, |c| c.depth)
}

/// Near the box's face by the base (x 200 mm, z 200 mm) with the tool pointing away from the
/// base: the wrist would sit in the column.
fn wrist_in_the_column() -> Pose {
    let r = nalgebra::UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::x())
        .unwrap()
        .coords;
    Pose::new([0.2, 0.0, 0.2], [r.x, r.y, r.z, r.w])
}

#[test]
fn following_a_pose_that_puts_the_wrist_in_the_column_stops_short_of_it() {
    // (before: the arm went there, link_5 33 mm into link_1; on the way the forearm comes
    // down onto the upper arm first)
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    let start = arm.tcp_pose();
    let goal = wrist_in_the_column().to_isometry().unwrap();
    arm.command(Command::Follow).unwrap();
    let mut deepest = 0.0f64;
    let mut reason = None;
    for k in 0..=400 {
        // the hand there over 2 s, then held
        let u = (k as f64 / 200.0).min(1.0);
        let p = start.translation.vector.lerp(&goal.translation.vector, u);
        let r = start.rotation.slerp(&goal.rotation, u).coords;
        if let Err(e) = arm.push_target(&Pose::new([p.x, p.y, p.z], [r.x, r.y, r.z, r.w])) {
            panic!("{k} {e}: {:?}", arm.status());
        }
        arm.step(DT).unwrap();
        deepest = deepest.max(self_depth(&arm));
        if let Some(SimError::Unreachable { reason: r, .. }) = arm.status().last_error {
            reason.get_or_insert(r);
        }
    }
    let st = arm.status();
    assert!(
        deepest <= st_tolerance(),
        "{:.1} mm into itself",
        deepest * 1e3
    );
    let reason = reason.expect("the pose refused");
    // in the operator's words, not the URDF's
    assert!(
        reason.contains("the forearm would hit the upper arm"),
        "{reason}"
    );
    assert!(st.flags.following && !st.flags.protective_stop, "{st:?}");
    // the tool waited on the way, well short of the pose asked for
    assert!(
        (pos(&arm) - goal.translation.vector).norm() > 0.02,
        "{st:?}"
    );
    // a pose clear of the column is followed again and the error clears
    for _ in 0..300 {
        let p = start.translation.vector;
        let r = start.rotation.coords;
        arm.push_target(&Pose::new([p.x, p.y, p.z], [r.x, r.y, r.z, r.w]))
            .unwrap();
        arm.step(DT).unwrap();
        deepest = deepest.max(self_depth(&arm));
    }
    let st = arm.status();
    assert!(
        (pos(&arm) - start.translation.vector).norm() < 1e-3,
        "{st:?}"
    );
    assert!(st.last_error.is_none(), "{st:?}");
    assert!(deepest <= st_tolerance());
}

fn st_tolerance() -> f64 {
    SimParams::default().contact_tolerance
}

#[test]
fn a_move_that_would_put_the_wrist_in_the_column_is_refused_before_it_starts() {
    let mut arm = SimArm::farhand_default();
    let before = arm.joints();
    let err = arm
        .command(Command::MoveTo {
            pose: wrist_in_the_column(),
        })
        .unwrap_err();
    assert!(
        matches!(&err, SimError::Unreachable { reason, .. } if reason.contains("would hit")),
        "{err}"
    );
    run(&mut arm, 0.5);
    assert_eq!(arm.joints(), before);
    // random moves and turns about the box never take the arm into itself: refused up front,
    // or (between the checked points of a line) stopped by the guard
    let mut rng = Xs(11);
    let (mut refused, mut hits) = (0, 0);
    for _ in 0..60 {
        let p = [
            0.2 + 0.42 * rng.u(),
            -0.3 + 0.6 * rng.u(),
            0.05 + 0.35 * rng.u(),
        ];
        let axis = Vector3::new(rng.g(), rng.g(), rng.g()).normalize();
        let r = nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(axis),
            3.0 * rng.u(),
        )
        .coords;
        arm.command(Command::Reset).unwrap();
        match arm.command(Command::MoveTo {
            pose: Pose::new(p, [r.x, r.y, r.z, r.w]),
        }) {
            Ok(()) => {
                for _ in 0..600 {
                    arm.step(DT).unwrap();
                    assert!(self_depth(&arm) <= st_tolerance(), "{:?}", arm.status());
                    if arm.is_settled() {
                        break;
                    }
                }
            }
            Err(e) => {
                refused += 1;
                hits += usize::from(e.to_string().contains("would hit"));
            }
        }
    }
    // (this seed: 45 refused, 2 of them for hitting itself; the others out of reach)
    assert!(
        refused < 60 && hits > 0,
        "{refused} refused, {hits} for hitting itself"
    );
}

#[test]
fn parts_are_paired_by_the_joints_between_them_in_other_urdfs_too() {
    use farhand_robot::body::ArmBody;
    use farhand_robot::{FARHAND_ARM_URDF, FARHAND_TCP_LINK, SELF_CLEARANCE_M, ToolGeometry};
    // a cover fixed to the upper arm, in the chain before the elbow joint; a flange fixed
    // after link_6; the elbow's visual a sphere (no shape here)
    let urdf = FARHAND_ARM_URDF
        .replace(r#"<parent link="link_2"/>"#, r#"<parent link="cover_2"/>"#)
        .replace(
            r#"<joint name="joint_3" type="revolute">"#,
            r#"<joint name="cover_joint" type="fixed">
    <parent link="link_2"/>
    <child link="cover_2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="cover_2">
    <visual>
      <origin xyz="0 0 0.30" rpy="0 0 0"/>
      <geometry><box size="0.10 0.12 0.24"/></geometry>
    </visual>
  </link>
  <joint name="joint_3" type="revolute">"#,
        )
        .replace(
            r#"<geometry><cylinder radius="0.055" length="0.16"/></geometry>"#,
            r#"<geometry><sphere radius="0.06"/></geometry>"#,
        )
        .replace(
            r#"<joint name="tool0_joint" type="fixed">
    <parent link="link_6"/>"#,
            r#"<joint name="flange_joint" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="flange">
    <visual>
      <origin xyz="0.01 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.02"/></geometry>
    </visual>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="flange"/>"#,
        );
    assert!(urdf.contains("cover_2") && urdf.contains("flange") && urdf.contains("sphere"));
    let model = ArmModel::from_urdf_str(&urdf, FARHAND_TCP_LINK).unwrap();
    assert!(model.link_names().any(|n| n == "cover_2"));
    let body = ArmBody::of(&model);
    let tool = ToolGeometry::default();
    // home is clear of itself: the cover moves with the upper arm (one body with it), so it
    // is not checked against the upper arm or the elbow; the flange is the tool's
    // (before, with parts ranked by their place in the chain: the cover 77 mm into the elbow)
    let home = SimParams::default().home;
    let tcp = model.fk(&home);
    assert_eq!(
        body.self_contact(&model, &home, &tcp, &tool, SELF_CLEARANCE_M),
        None
    );
    // the forearm folded onto the upper arm is found though the elbow has no shape
    let mut q = home;
    q[1] = 0.0;
    q[2] = 2.5;
    let tcp = model.fk(&q);
    let c = body
        .self_contact(&model, &q, &tcp, &tool, 0.0)
        .expect("a collision");
    assert_eq!(c.part, "link_4", "{c:?}");
    assert!(c.object == "link_2" || c.object == "cover_2", "{c:?}");
    // and the arm on that model works: a move down from home is not refused
    let mut arm = SimArm::new(model, Scene::empty(), SimParams::default()).unwrap();
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, -0.1],
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
}

#[test]
fn following_with_the_hand_swinging_about_a_pose_near_the_arm_keeps_it_clear_of_itself() {
    // follows random poses with each of the tools, and where one takes the arm near itself,
    // targets jumping 3 cm and turning about where it waits: near the wrist's singularity the
    // joints lag their goals and cut across (before: the gap closed to -0.43 mm in the sixth
    // run, a protective stop that ended follow mode)
    use farhand_robot::{CutoutShape, SELF_CLEARANCE_M, ToolGeometry};
    use nalgebra::UnitQuaternion;
    let gap = |arm: &SimArm, within: f64| {
        let body = farhand_robot::body::ArmBody::of(arm.model());
        let c = body.self_contact(
            arm.model(),
            &arm.joints(),
            &arm.tcp_pose(),
            &arm.params().tool,
            within,
        );
        c.map_or(within, |c| within - c.depth)
    };
    let tools = [
        ToolGeometry::default(),
        ToolGeometry::holding(
            CutoutShape::Star {
                outer_radius: 0.07,
                inner_radius: 0.0267,
            },
            0.01,
        )
        .unwrap(),
        ToolGeometry::holding(CutoutShape::Round { diameter: 0.08 }, 0.01).unwrap(),
        ToolGeometry::holding(CutoutShape::Triangle { circumradius: 0.05 }, 0.01).unwrap(),
    ];
    let mut rng = Xs(31337);
    let r = |rng: &mut Xs, a: f64, b: f64| a + (b - a) * rng.u();
    let rot = |rng: &mut Xs| {
        let axis = Vector3::new(rng.g(), rng.g(), rng.g()).normalize();
        // (up to 3.14 rad, not pi: the draws of the review run that found the defect)
        #[allow(clippy::approx_constant)]
        let angle = r(rng, 0.0, 3.14);
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle)
    };
    // pushes a target and steps: false if the target was refused (out of the box: the hand
    // goes on to the next); a protective stop for hitting itself is kept, and any is resumed
    let push = |arm: &mut SimArm, p: Vector3<f64>, q: UnitQuaternion<f64>, stops: &mut Vec<_>| {
        let c = q.coords;
        if arm
            .push_target(&Pose::new([p.x, p.y, p.z], [c.x, c.y, c.z, c.w]))
            .is_err()
        {
            return false;
        }
        arm.step(DT).unwrap();
        let st = arm.status();
        if st.flags.protective_stop {
            if let Some(SimError::Collision { part, object, .. }) = st.last_error
                && object != "table"
            {
                stops.push((part, object));
            }
            arm.command(Command::Resume).unwrap();
            arm.command(Command::Follow).unwrap();
        }
        true
    };
    let (mut near, mut smallest, mut stops) = (0, f64::INFINITY, Vec::new());
    for trial in 0..6 {
        let mut arm = SimArm::new(
            ArmModel::farhand_arm(),
            Scene::empty(),
            SimParams::default(),
        )
        .unwrap();
        arm.set_tool(tools[trial % 4].clone());
        arm.command(Command::SetSpeed(1.0)).unwrap();
        let start = arm.tcp_pose();
        let goal = Vector3::new(
            r(&mut rng, 0.2, 0.62),
            r(&mut rng, -0.3, 0.3),
            r(&mut rng, 0.02, 0.4),
        );
        let turn = rot(&mut rng);
        arm.command(Command::Follow).unwrap();
        let mut closest = f64::INFINITY;
        for i in 0..300 {
            let u = (i as f64 / 100.0).min(1.0);
            let p = start.translation.vector.lerp(&goal, u);
            if !push(&mut arm, p, start.rotation.slerp(&turn, u), &mut stops) {
                arm.step(DT).unwrap();
            }
            closest = closest.min(gap(&arm, 0.05));
        }
        if closest >= 0.008 {
            continue;
        }
        near += 1;
        let here = arm.tcp_pose();
        for j in 0..40 {
            let p = here.translation.vector + Vector3::new(rng.g(), rng.g(), rng.g()) * 0.03;
            let q = if j % 2 == 0 {
                rot(&mut rng)
            } else {
                UnitQuaternion::from_axis_angle(
                    &(here.rotation * Vector3::z_axis()),
                    r(&mut rng, -3.0, 3.0),
                ) * here.rotation
            };
            for _ in 0..30 {
                if !push(&mut arm, p, q, &mut stops) {
                    break;
                }
                closest = closest.min(gap(&arm, 0.05));
            }
        }
        smallest = smallest.min(closest);
    }
    assert!(near >= 1, "no run came near the arm itself");
    assert!(
        smallest >= SELF_CLEARANCE_M - 1e-6 && stops.is_empty(),
        "closest {:.2} mm; stops {stops:?}",
        smallest * 1e3
    );
}

#[test]
fn a_tool_swung_down_at_the_table_stops_short_of_it_still_following() {
    // two of a review's cases (empty scene, the arm resting low, the hand turning the tool as
    // it lowers it): before, the step was judged by its stopping point alone, so a part went
    // on into the table between clear stopping points (0.45 mm, then the guard's protective
    // stop that ended follow mode), and the brake that refused a step took the held star from
    // 0.44 to 0.565 mm, past the guard's limit, unchecked
    use farhand_robot::body::{ArmBody, TABLE};
    use farhand_robot::{CutoutShape, TOUCH_SLACK_M, ToolGeometry};
    use nalgebra::{Quaternion, UnitQuaternion};
    let q = |x: f64, y: f64, z: f64, w: f64| {
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
    };
    let star = ToolGeometry::holding(
        CutoutShape::Star {
            outer_radius: 0.07,
            inner_radius: 0.0267,
        },
        0.01,
    )
    .unwrap();
    let cases = [
        (
            ToolGeometry::default(),
            [0.394298, 0.207916, 0.039410],
            q(0.986238, 0.165317, 0.000361, -0.002154),
            [0.356678, 0.221944, 0.009193],
            q(0.405401, -0.419359, 0.038753, 0.811348),
            9.0,
        ),
        (
            star,
            [0.598248, -0.114455, 0.033645],
            q(0.976251, 0.215543, -0.004696, 0.021267),
            [0.639811, -0.158940, 0.011456],
            q(0.469792, 0.646705, -0.279996, -0.531669),
            42.0,
        ),
    ];
    for (tool, p0, r0, p1, r1, steps) in cases {
        let mut arm = SimArm::new(
            ArmModel::farhand_arm(),
            Scene::empty(),
            SimParams::default(),
        )
        .unwrap();
        arm.set_tool(tool);
        arm.command(Command::SetSpeed(1.0)).unwrap();
        let c = r0.coords;
        arm.command(Command::MoveTo {
            pose: Pose::new(p0, [c.x, c.y, c.z, c.w]),
        })
        .unwrap();
        run_until_settled(&mut arm, 10.0);
        arm.command(Command::Follow).unwrap();
        let start = arm.tcp_pose();
        let body = ArmBody::of(arm.model());
        let (mut deepest, mut refused) = (0.0f64, false);
        for i in 0..300 {
            let u = ((i + 1) as f64 / steps).min(1.0);
            let p = start.translation.vector.lerp(&Vector3::from(p1), u);
            let r = start.rotation.slerp(&r1, u).coords;
            // (a target past the box's face is refused: the last one in it stands)
            let _ = arm.push_target(&Pose::new([p.x, p.y, p.z], [r.x, r.y, r.z, r.w]));
            arm.step(DT).unwrap();
            let st = arm.status();
            assert!(!st.flags.protective_stop, "step {i}: {st:?}");
            refused |= matches!(st.last_error, Some(SimError::Unreachable { .. }));
            let depth = body
                .contacts(
                    arm.model(),
                    &arm.joints(),
                    &arm.tcp_pose(),
                    &arm.params().tool,
                    arm.scene(),
                    0.0,
                )
                .into_iter()
                .filter(|c| c.object == TABLE)
                .map(|c| c.depth)
                .fold(0.0, f64::max);
            deepest = deepest.max(depth);
        }
        assert!(refused && arm.status().flags.following);
        assert!(
            deepest <= TOUCH_SLACK_M + 1e-6,
            "{:.3} mm into the table",
            deepest * 1e3
        );
    }
}

#[test]
fn a_followed_tool_set_down_in_a_cutout_climbs_out_of_it_rather_than_through_its_rim() {
    // A target set down in a hole and the next one on its rim: the straight way between them
    // cut through the rim (the peg 10 mm below the top crossing the row of holes at 0.2 m/s:
    // 0.69 mm into the plate, a protective stop; the held triangle and star slid 10 mm down
    // out of their cut-outs: 0.56 and 0.51 mm). The tool now climbs out first.
    use farhand_robot::scene::CutoutShape;
    let follow = |mut arm: SimArm, secs: f64, hand: &dyn Fn(f64) -> [f64; 3]| {
        arm.command(Command::Follow).unwrap();
        let q = arm.tcp_pose().rotation.coords;
        let quat = [q.x, q.y, q.z, q.w];
        let (mut t, mut next) = (0.0f64, 0.0);
        while t < secs {
            if t >= next {
                arm.push_target(&Pose::new(hand(t), quat)).unwrap();
                next += 1.0 / 90.0;
            }
            arm.step(DT).unwrap();
            t += DT;
            let st = arm.status();
            assert!(
                st.flags.following && !st.flags.protective_stop,
                "at {t:.2} s: {:?}",
                st.last_error
            );
        }
    };
    let mut arm = SimArm::farhand_default();
    over(&mut arm, [0.335, 0.19, 0.07]);
    follow(arm, 3.5, &|t| {
        let y = 0.19 - 0.2 * (t - 1.0).max(0.0);
        [0.335, y.max(-0.2), 0.07 - 0.03 * t.min(1.0)]
    });
    for (name, shape) in [
        ("triangle", CutoutShape::Triangle { circumradius: 0.05 }),
        (
            "star",
            CutoutShape::Star {
                outer_radius: 0.07,
                inner_radius: 0.07 * 0.382,
            },
        ),
    ] {
        let mut arm = SimArm::farhand_default();
        arm.set_scene(Scene::shapes_plate());
        arm.set_tool(farhand_robot::ToolGeometry::holding(shape, 0.008).unwrap());
        let c = arm.scene().plates()[0].cutout_centre(name).unwrap();
        over(&mut arm, [c[0], c[1], c[2] + 0.02]);
        arm.command(Command::Rotate {
            axis: [0.0, 0.0, 1.0],
            angle: std::f64::consts::PI,
        })
        .unwrap();
        run_until_settled(&mut arm, 10.0);
        follow(arm, 4.0, &|t| {
            let y = c[1] + 0.08 * (t - 1.5).clamp(0.0, 1.0);
            [c[0], y, c[2] + 0.02 - 0.03 * t.min(1.0)]
        });
    }
}

#[test]
fn a_followed_noisy_hand_landing_on_the_plate_at_speed_is_set_down_on_it() {
    // A hand that lands on the plate and stays there adds only its tracker's noise to the
    // path; taken for room to go on, the noise's length let the setpoint come down onto the
    // surface at the hand's speed, and the joints went past it (0.25 m/s, 0.2 mm of sideways
    // noise, the hand 2 mm below the top: 0.58 mm into the plate, a protective stop)
    for (speed, noise) in [(0.1, 0.0004), (0.2, 0.0002), (0.25, 0.0002)] {
        let mut arm = SimArm::farhand_default();
        over(&mut arm, [0.4, -0.1, 0.07]);
        arm.command(Command::Follow).unwrap();
        let q = arm.tcp_pose().rotation.coords;
        let quat = [q.x, q.y, q.z, q.w];
        let mut state = 12345u64;
        let mut jitter = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * noise * 12f64.sqrt()
        };
        let (mut t, mut next) = (0.0f64, 0.0);
        while t < 2.0 {
            if t >= next {
                let z = 0.07 - (speed * t).min(0.022);
                arm.push_target(&Pose::new([0.4 + jitter(), -0.1 + jitter(), z], quat))
                    .unwrap();
                next += 1.0 / 90.0;
            }
            arm.step(DT).unwrap();
            t += DT;
            let st = arm.status();
            assert!(
                st.flags.following && !st.flags.protective_stop,
                "{speed} m/s, noise {noise}, at {t:.2} s: {:?}",
                st.last_error
            );
        }
        assert!((pos(&arm).z - 0.0501).abs() < 1e-3, "{}", pos(&arm).z);
    }
}

/// Moves the arm from home by `dy` sideways then `dz` down, then rotates the tool by `angle`
/// about `axis` at speed scale `speed`: `None` if the rotation is refused (nothing moved),
/// else the largest distance of the TCP from where it stood during the rotation (m), with the
/// arm's status once it settled and how far the tool turned (rad).
fn rotation_excursion(
    dy: f64,
    dz: f64,
    axis: [f64; 3],
    angle: f64,
    speed: f64,
) -> Option<(f64, RobotStatus, f64)> {
    let mut arm = SimArm::farhand_default();
    arm.command(Command::MoveBy {
        delta: [0.0, dy, 0.0],
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, -dz],
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
    arm.command(Command::SetSpeed(speed)).unwrap();
    let (p0, r0) = (pos(&arm), arm.tcp_pose().rotation);
    if arm.command(Command::Rotate { axis, angle }).is_err() {
        assert!(pos(&arm) == p0 && arm.is_settled());
        return None;
    }
    let mut worst = 0.0f64;
    for _ in 0..3000 {
        arm.step(DT).unwrap();
        worst = worst.max((pos(&arm) - p0).norm());
        if arm.is_settled() {
            break;
        }
    }
    let turned = arm.tcp_pose().rotation.angle_to(&r0);
    Some((worst, arm.status(), turned))
}

#[test]
fn a_rotation_about_a_horizontal_axis_holds_the_tcp_on_its_spot() {
    // the review's map: beside the plate at y = 0.28, tilting the tool 30 degrees about base x
    // swung the TCP 19.7 mm off (into the plate: a protective stop after 12 degrees) at
    // z = 0.02, 18.4 mm at 0.11, 10.6 mm at 0.19; the mirror case 0.2 mm. The wrist near its
    // singularity needed the hand's joints faster than their limits: they lagged behind their
    // goals and cut across in joint space.
    let x = [1.0, 0.0, 0.0];
    let y = [0.0, 1.0, 0.0];
    let a = 30f64.to_radians();
    let (mut report, mut failed) = (Vec::new(), Vec::new());
    for (dy, dz, axis, angle, speed) in [
        (0.28, 0.27, x, a, 0.5),
        (0.28, 0.18, x, a, 0.5),
        (0.28, 0.10, x, a, 0.5),
        (0.28, 0.18, x, -a, 0.5),
        (0.15, 0.18, x, a, 0.5),
        (-0.28, 0.27, x, a, 0.5),
        (-0.28, 0.18, x, -a, 0.5),
        (0.28, 0.27, y, a, 0.5),
        (0.28, 0.18, x, a, 1.0),
        (0.0, 0.15, x, 2.0 * a, 1.0),
    ] {
        let Some((worst, st, turned)) = rotation_excursion(dy, dz, axis, angle, speed) else {
            report.push(format!("{dy} {dz} {axis:?} {angle:.2}: refused"));
            continue;
        };
        report.push(format!(
            "{dy} {dz} {axis:?} {angle:.2} x{speed}: {:.3} mm",
            worst * 1e3
        ));
        if !(worst < 3e-4 && st.last_error.is_none() && (turned - angle.abs()).abs() < 1e-3) {
            failed.push(format!(
                "{dy} {dz} {axis:?} {angle:.2} x{speed}: off by {:.2} mm, turned {:.1} deg, {:?}",
                worst * 1e3,
                turned.to_degrees(),
                st.last_error
            ));
        }
    }
    assert!(failed.is_empty(), "{failed:#?}\n{report:#?}");
    println!("{report:#?}");
}

#[test]
fn a_commanded_move_whose_tool_would_go_into_a_plate_is_refused_before_it_starts() {
    // before: each was accepted and protective-stopped part-way by the guard
    let refused = |r: Result<(), SimError>, what: &str| {
        assert!(
            matches!(&r, Err(SimError::Unreachable { reason, .. }) if reason.contains("would hit the")
                && reason.ends_with("plate")),
            "{what}: {r:?}"
        );
    };
    let mut arm = SimArm::farhand_default();
    let plate = arm.scene().plate("trajectory_plate").unwrap().clone();
    let top = plate.to_base([0.05, -0.2], 0.0); // solid area
    // beside the plate, low: sideways through its edge (both ends clear of it)
    over(&mut arm, [0.394, 0.28, 0.29]);
    over(&mut arm, [0.394, 0.28, 0.02]);
    let p = pos(&arm);
    refused(
        arm.command(Command::MoveBy {
            delta: [0.0, -0.1, 0.0],
        }),
        "through the edge",
    );
    refused(
        arm.command(Command::MoveTo {
            pose: Pose::new([0.394, 0.1, 0.02], quat_of(&arm)),
        }),
        "move to through the edge",
    );
    run(&mut arm, 0.5);
    assert_eq!(pos(&arm), p);
    over(&mut arm, [0.394, 0.28, 0.1]);
    // a held square flat 1 mm above the plate, tilted: its edge would dip into it
    arm.set_tool(
        farhand_robot::ToolGeometry::holding(
            farhand_robot::scene::CutoutShape::Square { side: 0.04 },
            0.008,
        )
        .unwrap(),
    );
    over(&mut arm, [top[0], top[1], top[2] + 0.03]);
    over(&mut arm, [top[0], top[1], top[2] + 0.001]);
    refused(
        arm.command(Command::Rotate {
            axis: [1.0, 0.0, 0.0],
            angle: 0.3,
        }),
        "tilt",
    );
    // touching (0.15 mm in): it may slide along and back out, not go deeper
    arm.set_tool(farhand_robot::ToolGeometry::default());
    over(&mut arm, [top[0], top[1], top[2] - 0.00015]);
    assert!(arm.status().flags.collision && arm.status().last_error.is_none());
    arm.command(Command::MoveBy {
        delta: [-0.02, 0.0, 0.0],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    assert!(!arm.status().flags.protective_stop);
    refused(
        arm.command(Command::MoveBy {
            delta: [0.0, 0.0, -0.0002],
        }),
        "deeper",
    );
    // undo takes it back the way it came: along the plate
    arm.command(Command::Undo).unwrap();
    run_until_settled(&mut arm, 5.0);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, 0.01],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    let s = arm.status();
    assert!(!s.flags.protective_stop && !s.flags.collision && s.last_error.is_none());
    // a peg that fits a hole still goes in, and not sideways through its wall
    let hole = plate.cutout_centre("hole_17mm_2").unwrap();
    over(&mut arm, [hole[0], hole[1], hole[2] + 0.01]);
    over(&mut arm, [hole[0], hole[1], hole[2] - 0.015]);
    refused(
        arm.command(Command::MoveBy {
            delta: [0.0, 0.005, 0.0],
        }),
        "through the hole's wall",
    );
    arm.command(Command::MoveBy {
        delta: [0.0, 0.0, 0.03],
    })
    .unwrap();
    run_until_settled(&mut arm, 5.0);
    assert!(!arm.status().flags.protective_stop && !arm.status().flags.collision);
}

#[test]
fn home_gets_out_of_a_hole_from_beside_a_plate_and_after_turns_past_half_a_turn() {
    // before: from the hole and from low beside the plate home's straight line dragged the tool
    // through the plate (a protective stop, 0.6-1.7 mm in; home again crept further in); after
    // 100 + 100 degrees about the tool axis home was refused ("the path needs a change of arm
    // configuration": the joints' way was tried only where the line "would hit")
    let z = [0.0, 0.0, -1.0]; // the tool axis at home (pointing down)
    let by = |x: f64, y: f64, z: f64| Command::MoveBy { delta: [x, y, z] };
    let turn = |deg: f64| Command::Rotate {
        axis: z,
        angle: deg.to_radians(),
    };
    let cases: Vec<(&str, Vec<Command>)> = vec![
        (
            "peg in a hole",
            vec![
                by(-0.059, 0.0, 0.0),
                by(0.0, 0.21, 0.0),
                by(0.0, 0.0, -0.26),
            ],
        ),
        (
            "low left of the plate",
            vec![by(0.0, 0.28, 0.0), by(0.0, 0.0, -0.28)],
        ),
        (
            "low right of the plate",
            vec![by(0.0, -0.28, 0.0), by(0.0, 0.0, -0.28)],
        ),
        ("turned 100 + 100", vec![turn(100.0), turn(100.0)]),
        ("turned -100 - 100", vec![turn(-100.0), turn(-100.0)]),
        (
            "low left, turned 100 + 100",
            vec![
                by(0.0, 0.28, 0.0),
                by(0.0, 0.0, -0.28),
                turn(100.0),
                turn(100.0),
            ],
        ),
        (
            "in the hole, turned 100 + 100",
            vec![
                by(-0.059, 0.0, 0.0),
                by(0.0, 0.21, 0.0),
                by(0.0, 0.0, -0.26),
                turn(100.0),
                turn(100.0),
            ],
        ),
    ];
    let home = SimParams::default().home;
    let mut failed = Vec::new();
    for (name, cmds) in cases {
        let mut arm = SimArm::farhand_default();
        for c in cmds {
            arm.command(c.clone())
                .unwrap_or_else(|e| panic!("{name}: {c:?}: {e}"));
            run_until_settled(&mut arm, 20.0);
        }
        let r = arm.command(Command::Home);
        let mut deepest = 0.0f64;
        for _ in 0..3000 {
            arm.step(DT).unwrap();
            let s = arm.status();
            deepest = s.contacts.iter().map(|c| c.depth).fold(deepest, f64::max);
            if arm.is_settled() {
                break;
            }
        }
        let s = arm.status();
        let off = arm
            .joints()
            .iter()
            .zip(&home)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if r.is_err() || off > 1e-6 || s.flags.protective_stop || deepest > 2e-4 {
            failed.push(format!(
                "{name}: {r:?}, {off:.3} rad from home, {:?}, {:.2} mm into the plate",
                s.last_error,
                deepest * 1e3
            ));
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
}

#[test]
fn moves_along_the_box_faces_stay_in_it_and_a_goal_on_a_face_is_taken() {
    // before: at the back face (move 194 mm back from home: x = 0.2000) every sideways move at
    // speed 0.75 or more was accepted and then protective-stopped 0.2 mm outside the box (the
    // guard's stopping point, each joint braking on its own, left the line by 0.5 mm); at
    // x = 0.204 they were fine. And a move to the front face (226 mm forward: the home TCP is
    // at x = 0.394018, 0.394 on the wire's 0.1 mm) was refused while 225.9 mm was taken.
    let ws = SimParams::default().workspace;
    let mut failed = Vec::new();
    for speed in [0.5, 0.75, 1.0] {
        for dy in [0.1, -0.1, 0.2, -0.2, 0.3, -0.3] {
            let mut arm = SimArm::farhand_default();
            arm.command(Command::SetSpeed(speed)).unwrap();
            arm.command(Command::MoveBy {
                delta: [-0.194, 0.0, 0.0],
            })
            .unwrap();
            run_until_settled(&mut arm, 10.0);
            let r = arm.command(Command::MoveBy {
                delta: [0.0, dy, 0.0],
            });
            let mut out = 0.0f64;
            for _ in 0..1000 {
                arm.step(DT).unwrap();
                out = out.max(ws.min[0] - pos(&arm).x);
                if arm.is_settled() {
                    break;
                }
            }
            let s = arm.status();
            if r.is_err() || s.flags.protective_stop || out > 1e-6 {
                failed.push(format!(
                    "x{speed} {dy}: {r:?} {:.3} mm out, {:?}",
                    out * 1e3,
                    s.last_error
                ));
            }
        }
    }
    // a pause in mid-move along the face stops on the line, in the box
    let mut arm = SimArm::farhand_default();
    arm.command(Command::SetSpeed(1.0)).unwrap();
    arm.command(Command::MoveBy {
        delta: [-0.194, 0.0, 0.0],
    })
    .unwrap();
    run_until_settled(&mut arm, 10.0);
    arm.command(Command::MoveBy {
        delta: [0.0, 0.3, 0.0],
    })
    .unwrap();
    run(&mut arm, 0.4);
    arm.command(Command::Pause).unwrap();
    let mut out = 0.0f64;
    for _ in 0..50 {
        arm.step(DT).unwrap();
        out = out.max(ws.min[0] - pos(&arm).x);
    }
    if out > 1e-6 || arm.status().flags.protective_stop {
        failed.push(format!("paused along the face: {:.3} mm out", out * 1e3));
    }
    // the front face
    for (dx, ok) in [(0.226, true), (0.2259, true), (0.2262, false)] {
        let mut arm = SimArm::farhand_default();
        let r = arm.command(Command::MoveBy {
            delta: [dx, 0.0, 0.0],
        });
        if r.is_ok() != ok {
            failed.push(format!("{dx} forward: {r:?}"));
        }
        if ok {
            run_until_settled(&mut arm, 10.0);
            let s = arm.status();
            if s.flags.protective_stop || (pos(&arm).x - 0.394018 - dx).abs() > 1e-5 {
                failed.push(format!(
                    "{dx} forward: at {:?}, {:?}",
                    s.ee_mm, s.last_error
                ));
            }
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
}

#[test]
fn moving_stays_set_while_the_fingers_travel() {
    // before: `moving` covered the joints only, false through a close's 0.8 s of finger travel
    // (a client waiting for `!moving` lifted before the fingers had closed)
    let mut arm = SimArm::farhand_default();
    arm.command(Command::Gripper(GripperCommand::Close))
        .unwrap();
    let mut t = 0.0;
    while arm.status().gripper.opening > 0.0 {
        arm.step(DT).unwrap();
        t += DT;
        let s = arm.status();
        let travelling = s.gripper.opening > 0.0;
        assert_eq!(
            s.flags.moving, travelling,
            "{t:.2} s: opening {} moving {}",
            s.gripper.opening, s.flags.moving
        );
        assert!(t < 2.0);
    }
    assert!((t - 0.8).abs() < 0.011, "{t}");
    assert!(!arm.status().flags.moving);
    assert_eq!(arm.status().flags.label(), "idle");
    // paused, the fingers stand, and the flag says so; on resume they travel again
    arm.command(Command::Gripper(GripperCommand::Open)).unwrap();
    run(&mut arm, 0.1);
    assert!(arm.status().flags.moving);
    assert_eq!(arm.status().flags.label(), "moving");
    arm.command(Command::Pause).unwrap();
    run(&mut arm, 0.1);
    assert!(!arm.status().flags.moving);
    arm.command(Command::Resume).unwrap();
    run(&mut arm, 0.1);
    assert!(arm.status().flags.moving);
}

#[test]
fn an_accepted_command_clears_the_error_of_a_refused_one() {
    // PROTOCOL.md: `error` is set after refusing a command or failing to reach a target, until
    // the next accepted command; before, it stayed through accepted commands that are not
    // moves (resume, gripper, faster...)
    let accepted = [
        Command::Resume,
        Command::Gripper(GripperCommand::Close),
        Command::Faster,
        Command::Slower,
        Command::SetSpeed(0.3),
        Command::Pause,
        Command::Follow,
        Command::StopFollow,
        Command::Stop,
    ];
    let mut kept = Vec::new();
    for cmd in accepted {
        let mut arm = SimArm::farhand_default();
        let refused = arm.command(Command::MoveBy {
            delta: [0.0, 0.0, 1.0],
        });
        assert!(refused.is_err() && arm.status().last_error.is_some());
        arm.command(cmd.clone()).unwrap();
        if let Some(e) = arm.status().last_error {
            kept.push(format!("{cmd:?}: {e}"));
        }
    }
    assert!(kept.is_empty(), "{kept:#?}");
    // a refused one sets it, whatever it is
    let mut arm = SimArm::farhand_default();
    assert!(arm.command(Command::SetSpeed(f64::NAN)).is_err());
    assert!(arm.status().last_error.is_some());
}
