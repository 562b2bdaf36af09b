//! Registration (eq 1-6): exact recovery, the 30 x 20 cm / 1 mm goal, degenerate input.

use farhand_perception::{
    PerceptionError, RegistrationEvalConfig, TransformChain, register_rigid, run_registration_eval,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

fn apply(t: &Isometry3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    (t * Point3::from(*p)).coords
}

#[test]
fn exact_data_recovers_transform_to_machine_precision() {
    let truths = [
        Isometry3::from_parts(
            Translation3::new(0.3, -1.2, 2.5),
            UnitQuaternion::from_euler_angles(0.3, -1.1, 2.9),
        ),
        Isometry3::from_parts(
            Translation3::new(-4.0, 0.01, 0.0),
            UnitQuaternion::from_euler_angles(3.1, 0.0, -0.2),
        ),
        Isometry3::identity(),
    ];
    let src = vec![
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(0.3, 0.0, 0.0),
        Vector3::new(0.3, 0.2, 0.0),
        Vector3::new(0.0, 0.2, 0.0),
        Vector3::new(0.1, 0.05, 0.07),
    ];
    for truth in truths {
        let dst: Vec<_> = src.iter().map(|p| apply(&truth, p)).collect();
        let reg = register_rigid(&src, &dst).expect("registration");
        let dr = reg.transform.rotation.angle_to(&truth.rotation);
        let dt = (reg.transform.translation.vector - truth.translation.vector).norm();
        assert!(dr < 1e-12, "rotation error {dr:e}");
        assert!(dt < 1e-12, "translation error {dt:e}");
        assert!(reg.rms_residual_m < 1e-12);
        assert_eq!(reg.points, 5);
    }
}

#[test]
fn three_coplanar_points_and_a_mirror_set_give_a_proper_rotation() {
    // A reflected copy must still yield a rotation (det = +1), with a large residual.
    let src = vec![
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 1.0, 0.0),
        Vector3::new(0.0, 0.0, 1.0),
    ];
    let dst: Vec<_> = src.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
    let reg = register_rigid(&src, &dst).expect("registration");
    let m = reg.transform.rotation.to_rotation_matrix();
    assert!((m.matrix().determinant() - 1.0).abs() < 1e-12);
    assert!(reg.rms_residual_m > 0.1);
    // three points are enough
    let reg3 = register_rigid(&src[..3], &src[..3]).expect("three points");
    assert!(reg3.rms_residual_m < 1e-12);
}

#[test]
fn degenerate_input_is_rejected_with_clear_errors() {
    let a = Vector3::new(0.0, 0.0, 0.0);
    let b = Vector3::new(1.0, 0.0, 0.0);
    let c = Vector3::new(2.0, 0.0, 0.0);
    let d = Vector3::new(0.0, 1.0, 0.0);
    assert_eq!(
        register_rigid(&[a, b], &[a, b]),
        Err(PerceptionError::TooFewPoints { got: 2 })
    );
    assert!(matches!(
        register_rigid(&[a, b, c], &[a, b, c]),
        Err(PerceptionError::Degenerate {
            which: "source",
            ..
        })
    ));
    assert!(matches!(
        register_rigid(&[a, b, d], &[a, b, c]),
        Err(PerceptionError::Degenerate {
            which: "target",
            ..
        })
    ));
    assert!(matches!(
        register_rigid(&[a, a, a], &[a, b, d]),
        Err(PerceptionError::Degenerate { .. })
    ));
    assert_eq!(
        register_rigid(&[a, b, d], &[a, b]),
        Err(PerceptionError::LengthMismatch { src: 3, dst: 2 })
    );
    let nan = Vector3::new(f64::NAN, 0.0, 0.0);
    assert!(matches!(
        register_rigid(&[a, b, nan], &[a, b, d]),
        Err(PerceptionError::NonFinite { .. })
    ));
    let msg = register_rigid(&[a, b, c], &[a, b, c])
        .unwrap_err()
        .to_string();
    assert!(msg.contains("collinear"), "{msg}");
}

#[test]
fn noisy_corners_meet_the_accuracy_goal() {
    // Four corners of a 30 x 20 cm target, 1 mm noise: <= 1 deg and <= 1.5 mm (p95).
    let r = run_registration_eval(&RegistrationEvalConfig::default()).expect("eval");
    println!(
        "registration: rot mean {:.3} p95 {:.3} deg, trans mean {:.3} p95 {:.3} mm, residual {:.3} mm",
        r.rot_err_deg_mean,
        r.rot_err_deg_p95,
        r.trans_err_mm_mean,
        r.trans_err_mm_p95,
        r.rms_residual_mm_mean
    );
    assert!(r.rot_err_deg_p95 <= 1.0);
    assert!(r.trans_err_mm_p95 <= 1.5);
    // repeating with the box moved (the paper's procedure) tightens it
    let r3 = run_registration_eval(&RegistrationEvalConfig {
        placements: 3,
        ..RegistrationEvalConfig::default()
    })
    .expect("eval");
    assert!(r3.rot_err_deg_mean < r.rot_err_deg_mean);
}

#[test]
fn transform_chain_composes_headset_world_base() {
    let mut chain = TransformChain::default();
    let world_from_headset = Isometry3::from_parts(
        Translation3::new(0.5, 0.0, -1.0),
        UnitQuaternion::from_euler_angles(0.0, 0.4, 0.0),
    );
    let base_from_world = Isometry3::from_parts(
        Translation3::new(0.0, -0.8, 0.2),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 1.2),
    );
    let corners_world = [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(0.3, 0.0, 0.0),
        Vector3::new(0.3, 0.2, 0.0),
        Vector3::new(0.0, 0.2, 0.0),
    ];
    let corners_headset: Vec<_> = corners_world
        .iter()
        .map(|p| apply(&world_from_headset.inverse(), p))
        .collect();
    chain
        .calibrate_headset(&corners_headset, &corners_world)
        .expect("calibrate");
    let base_pts: Vec<_> = corners_world
        .iter()
        .map(|p| apply(&base_from_world, p))
        .collect();
    chain
        .calibrate_base(&corners_world, &base_pts)
        .expect("calibrate base");
    let p = Vector3::new(0.1, 0.2, 0.3);
    let expected = apply(&(base_from_world * world_from_headset), &p);
    let err = (chain.point_to_base(&p) - expected).norm();
    assert!(err < 1e-11, "chain error {err:e}");
    assert!((chain.point_to_headset(&chain.point_to_base(&p)) - p).norm() < 1e-12);
}
