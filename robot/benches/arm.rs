//! Cost of the arm's per-step work: FK, IK (cold and warm seeds), contact queries, one sim step.

use criterion::{Criterion, criterion_group, criterion_main};
use farhand_robot::eval::tool_down;
use farhand_robot::{
    ArmModel, Command, FOLLOW_STANDOFF_M, IkSolver, Pose, SimArm, SimParams, ToolGeometry,
};
use nalgebra::{Isometry3, Translation3, Vector3};
use std::hint::black_box;

fn kinematics(c: &mut Criterion) {
    let model = ArmModel::farhand_arm();
    let solver = IkSolver::default();
    let home = SimParams::default().home;
    let start = model.fk(&home);
    c.bench_function("fk", |b| b.iter(|| model.fk(black_box(&home))));
    // cold: 10 cm and 0.5 rad away from the seed
    let far = Isometry3::from_parts(
        Translation3::from(start.translation.vector + Vector3::new(0.05, 0.08, -0.05)),
        tool_down(0.5, 0.1),
    );
    c.bench_function("ik_solve_cold_10cm", |b| {
        b.iter(|| {
            solver
                .solve(&model, black_box(&far), black_box(&home))
                .unwrap()
        })
    });
    // warm: one control period of motion at 0.25 m/s (2.5 mm)
    let near = Isometry3::from_parts(
        Translation3::from(start.translation.vector + Vector3::new(0.0, 0.0025, 0.0)),
        start.rotation,
    );
    c.bench_function("ik_solve_warm_2.5mm", |b| {
        b.iter(|| {
            solver
                .solve(&model, black_box(&near), black_box(&home))
                .unwrap()
        })
    });
}

fn sim(c: &mut Criterion) {
    let dt = 0.01;
    let base = SimArm::farhand_default();
    let tool = ToolGeometry::default();
    let tcp = base.tcp_pose();
    c.bench_function("scene_contacts", |b| {
        b.iter(|| base.scene().contacts(&tool, black_box(&tcp)))
    });
    c.bench_function("sim_step_idle", |b| {
        let mut arm = base.clone();
        b.iter(|| arm.step(black_box(dt)).unwrap())
    });
    c.bench_function("sim_step_moving", |b| {
        let mut arm = base.clone();
        let mut dir = 1.0;
        b.iter(|| {
            if arm.is_settled() {
                arm.command(Command::MoveBy {
                    delta: [0.0, 0.2 * dir, 0.0],
                })
                .unwrap();
                dir = -dir;
            }
            arm.step(black_box(dt)).unwrap()
        })
    });
    c.bench_function("sim_step_following", |b| {
        let mut arm = base.clone();
        arm.command(Command::Follow).unwrap();
        let q = tcp.rotation.coords;
        let p0 = tcp.translation.vector;
        let mut k = 0u64;
        b.iter(|| {
            let a = k as f64 * 0.02;
            let target = [p0.x + 0.05 * a.cos(), p0.y + 0.05 * a.sin(), p0.z];
            arm.push_target(&Pose::new(target, [q.x, q.y, q.z, q.w]))
                .unwrap();
            k += 1;
            arm.step(black_box(dt)).unwrap()
        })
    });
    // the hand circling 1 mm below the trajectory plate's surface: every target set down on it
    let plate = base.scene().plate("trajectory_plate").unwrap();
    let on = plate.to_base([0.05, -0.2], 0.0);
    let low = Isometry3::from_parts(Translation3::new(on[0], on[1], on[2] - 0.001), tcp.rotation);
    c.bench_function("scene_rest_on_plates", |b| {
        b.iter(|| {
            base.scene()
                .rest_on_plates(&tool, black_box(&low), FOLLOW_STANDOFF_M)
        })
    });
    c.bench_function("sim_step_following_on_the_plate", |b| {
        let mut arm = base.clone();
        let p = arm.tcp_pose().translation.vector;
        arm.command(Command::MoveBy {
            delta: [on[0] - p.x, on[1] - p.y, on[2] + 0.001 - p.z],
        })
        .unwrap();
        while !arm.is_settled() {
            arm.step(dt).unwrap();
        }
        arm.command(Command::Follow).unwrap();
        let q = tcp.rotation.coords;
        let mut k = 0u64;
        b.iter(|| {
            let a = k as f64 * 0.02;
            let target = [
                on[0] + 0.02 * a.cos(),
                on[1] + 0.02 * a.sin(),
                on[2] - 0.001,
            ];
            arm.push_target(&Pose::new(target, [q.x, q.y, q.z, q.w]))
                .unwrap();
            k += 1;
            arm.step(black_box(dt)).unwrap()
        })
    });
}

criterion_group!(benches, kinematics, sim);
criterion_main!(benches);
