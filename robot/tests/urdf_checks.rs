//! Another user's URDF: what `ArmModel::from_urdf_str` refuses, and what it reads right.
use farhand_robot::{ArmModel, FARHAND_ARM_URDF, FARHAND_TCP_LINK, ModelError};

fn model(urdf: &str) -> Result<ArmModel, ModelError> {
    ArmModel::from_urdf_str(urdf, FARHAND_TCP_LINK)
}

#[test]
fn an_axis_of_huge_components_keeps_its_direction() {
    // its length overflows to infinity: normalised, it became the zero vector and the joint
    // moved nothing
    let m = model(&FARHAND_ARM_URDF.replacen(
        "<axis xyz=\"0 0 1\"/>",
        "<axis xyz=\"1e200 1e200 0\"/>",
        1,
    ))
    .unwrap();
    let a = m.joints()[0].axis;
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert!(
        (a.into_inner() - nalgebra::Vector3::new(s, s, 0.0)).norm() < 1e-12,
        "{a:?}"
    );
    let q0 = [0.0, 0.2, 0.6, 0.0, 0.77, 0.0];
    let mut q1 = q0;
    q1[0] = 1.0;
    let moved = (m.fk(&q1).translation.vector - m.fk(&q0).translation.vector).norm();
    assert!(moved > 0.1, "joint 1 moved the tool {moved} m");
    // a zero axis is still refused
    assert!(matches!(
        model(&FARHAND_ARM_URDF.replacen("<axis xyz=\"0 0 1\"/>", "<axis xyz=\"0 0 0\"/>", 1)),
        Err(ModelError::Invalid(m)) if m.contains("zero axis")
    ));
}

#[test]
fn a_visual_origin_that_is_not_finite_is_refused() {
    use farhand_robot::body::ArmBody;
    use farhand_robot::{SimParams, ToolGeometry};
    // the forearm folded onto the upper arm: a collision on the committed model
    let mut q = SimParams::default().home;
    q[1] = 0.0;
    q[2] = 2.5;
    let folded =
        |m: &ArmModel| ArmBody::of(m).self_contact(m, &q, &m.fk(&q), &ToolGeometry::default(), 0.0);
    assert!(folded(&model(FARHAND_ARM_URDF).unwrap()).is_some());
    // with the upper arm's shape at NaN it was accepted and never found in a collision
    let urdf = FARHAND_ARM_URDF.replacen(
        "<origin xyz=\"0 0 0.20\" rpy=\"0 0 0\"/>",
        "<origin xyz=\"0 0 NaN\" rpy=\"0 0 0\"/>",
        1,
    );
    assert_ne!(urdf, FARHAND_ARM_URDF);
    let e = model(&urdf).map(|m| folded(&m)).unwrap_err();
    assert_eq!(
        e,
        ModelError::Invalid("link `link_2`: a visual's origin is not finite".into())
    );
}

#[test]
fn an_acceleration_limit_of_zero_is_refused_and_none_is_the_default() {
    // acceleration="0" became the 10 rad/s^2 meant for a joint that gives none
    let urdf = FARHAND_ARM_URDF.replacen("acceleration=\"8.0\"", "acceleration=\"0\"", 1);
    assert_eq!(
        model(&urdf).map(|m| m.joints()[0].max_acceleration),
        Err(ModelError::Invalid(
            "joint `joint_1`: acceleration limit must be finite and positive (or left out)".into()
        ))
    );
    let urdf = FARHAND_ARM_URDF.replacen(" acceleration=\"8.0\"", "", 1);
    assert_eq!(
        model(&urdf).unwrap().joints()[0].max_acceleration,
        farhand_robot::model::DEFAULT_ACCELERATION
    );
}

#[test]
fn a_joint_between_links_the_urdf_does_not_have_is_refused() {
    // accepted with the base called `nowhere`: the real base's shape left the chain, and the
    // arm was no longer checked against it
    let urdf = FARHAND_ARM_URDF.replacen(
        "<parent link=\"base_link\"/>",
        "<parent link=\"nowhere\"/>",
        1,
    );
    assert_eq!(
        model(&urdf).map(|m| m.base_link().to_owned()),
        Err(ModelError::Invalid(
            "joint `joint_1`: its parent link `nowhere` is not in the URDF".into()
        ))
    );
    let urdf = FARHAND_ARM_URDF.replacen("<link name=\"link_3\">", "<link name=\"link_3b\">", 1);
    assert_eq!(
        model(&urdf).map(|m| m.base_link().to_owned()),
        Err(ModelError::Invalid(
            "joint `joint_3`: its child link `link_3` is not in the URDF".into()
        ))
    );
}

#[test]
fn a_visual_size_that_is_not_finite_and_positive_is_refused_in_a_urdf_1_0_too() {
    use farhand_robot::{Scene, SimArm, SimParams};
    // urdf-rs checks the sizes of a URDF 1.2 file only: one without the version attribute
    // (URDF 1.0) was accepted with a cylinder of negative radius, and `SimArm::new` panicked
    // in parry's `Cylinder::new` (`half_height.is_sign_positive() && radius.is_sign_positive()`)
    let v1_0 = FARHAND_ARM_URDF.replacen(" version=\"1.2\"", "", 1);
    assert_ne!(v1_0, FARHAND_ARM_URDF);
    assert!(model(&v1_0).is_ok());
    for (from, to) in [
        ("radius=\"0.09\"", "radius=\"-0.09\""),
        ("length=\"0.10\"", "length=\"-0.10\""),
        ("radius=\"0.09\"", "radius=\"NaN\""),
        ("length=\"0.10\"", "length=\"0\""),
    ] {
        let urdf = v1_0.replacen(from, to, 1);
        assert_ne!(urdf, v1_0);
        match model(&urdf) {
            Ok(m) => {
                let arm = SimArm::new(m, Scene::empty(), SimParams::default());
                panic!("{to} accepted (the arm built: {})", arm.is_ok());
            }
            Err(e) => assert_eq!(
                e,
                ModelError::Invalid(
                    "link `base_link`: a visual's size must be positive and at most 1000000 m"
                        .into()
                ),
                "{to}"
            ),
        }
    }
    let boxed = v1_0.replacen(
        "<cylinder radius=\"0.09\" length=\"0.10\"/>",
        "<box size=\"0.1 -0.1 0.1\"/>",
        1,
    );
    assert_ne!(boxed, v1_0);
    assert!(matches!(model(&boxed), Err(ModelError::Invalid(m)) if m.contains("size")));
}

#[test]
fn a_visual_too_large_for_the_collision_queries_is_refused() {
    use farhand_robot::{Scene, SimArm, SimParams};
    // finite and positive, as URDF 1.2 asks, but its squares overflow: SimArm::new panicked
    // in parry's EPA ("called `Option::unwrap()` on a `None` value", epa3.rs) when it first
    // checked the arm's body, for a cylinder's radius or a box's side of 1e155 and more
    for (from, to) in [
        ("radius=\"0.07\"", "radius=\"1e200\""),
        ("size=\"0.08 0.10", "size=\"1e155 0.10"),
        ("radius=\"0.07\"", "radius=\"1000001\""),
    ] {
        let urdf = FARHAND_ARM_URDF.replacen(from, to, 1);
        assert_ne!(urdf, FARHAND_ARM_URDF);
        match model(&urdf) {
            Ok(m) => {
                let arm = SimArm::new(m, Scene::empty(), SimParams::default());
                panic!("{to} accepted (the arm built: {})", arm.is_ok());
            }
            Err(e) => assert!(
                matches!(&e, ModelError::Invalid(m) if m.ends_with("a visual's size must be positive and at most 1000000 m")),
                "{to}: {e}"
            ),
        }
    }
    // a large one within the bound is still an arm
    let urdf = FARHAND_ARM_URDF.replacen("radius=\"0.07\"", "radius=\"1000\"", 1);
    assert!(model(&urdf).is_ok());
}
