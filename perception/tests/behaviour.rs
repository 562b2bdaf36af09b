//! Behaviour of the filters, the head-motion test and the pipeline, as scripts.

use farhand_perception::{
    FingertipKfParams, HeadMotionParams, ImuEvidence, OrientationInput, PalmSample, ParticleParams,
    PerceptionError, PipelineParams, TrackState, UkfParams, propagate_quaternion,
    quaternion_from_euler,
};
use nalgebra::{UnitQuaternion, Vector3};

const DT: f64 = 1.0 / 90.0;

#[test]
fn bad_params_are_rejected() {
    assert!(
        UkfParams {
            alpha: 0.0,
            ..UkfParams::default()
        }
        .check()
        .is_err()
    );
    assert!(
        UkfParams {
            kappa: -9.0,
            ..UkfParams::default()
        }
        .check()
        .is_err()
    );
    assert!(
        UkfParams {
            measurement_std_m: f64::NAN,
            ..UkfParams::default()
        }
        .check()
        .is_err()
    );
    assert!(
        ParticleParams {
            particles: 1,
            ..ParticleParams::default()
        }
        .check()
        .is_err()
    );
    assert!(
        FingertipKfParams {
            alpha: 1.5,
            ..FingertipKfParams::default()
        }
        .check()
        .is_err()
    );
    assert!(
        PipelineParams {
            lost_after_s: 0.01,
            ..PipelineParams::default()
        }
        .check()
        .is_err()
    );
    let mut bad_weight = UkfParams::default();
    bad_weight.modes[3].entry_weight = 0.0;
    assert!(bad_weight.check().is_err());
    for bad in [
        PipelineParams {
            head_release_s: 0.0,
            ..PipelineParams::default()
        },
        PipelineParams {
            head_max_offset_m: f64::NAN,
            ..PipelineParams::default()
        },
    ] {
        assert!(bad.check().is_err(), "{bad:?}");
    }
    let e = UkfParams {
        alpha: 2.0,
        ..UkfParams::default()
    }
    .check()
    .unwrap_err();
    assert!(e.to_string().contains("alpha"));
}

#[test]
fn ukf_tracks_a_ramp_and_rejects_a_jump() {
    let mut f = UkfParams::default().check().unwrap();
    let v = Vector3::new(0.2, 0.0, -0.1);
    for k in 0..90 {
        let t = k as f64 * DT;
        f.update(t, &(v * t)).unwrap();
    }
    let t = 90.0 * DT;
    assert!((f.velocity() - v).norm() < 1e-3);
    // a 5 cm glitch is gated and the estimate stays on the ramp
    let up = f
        .update(t, &(v * t + Vector3::new(0.05, 0.0, 0.0)))
        .unwrap();
    assert!(!up.accepted);
    assert!((f.position() - v * t).norm() < 1e-3);
    // time going backwards is an error, not a panic
    assert!(matches!(
        f.update(t - 1.0, &Vector3::zeros()),
        Err(PerceptionError::TimeWentBackwards { .. })
    ));
    // a long gap re-initialises at the measurement instead of extrapolating
    let up = f.update(t + 1.0, &Vector3::new(1.0, 1.0, 1.0)).unwrap();
    assert!(up.reinitialized);
    assert!((f.position() - Vector3::new(1.0, 1.0, 1.0)).norm() < 1e-12);
}

#[test]
fn ukf_guards_its_cholesky_factor() {
    // A near-singular start (tiny initial spreads) must not break the filter.
    let mut f = UkfParams {
        initial_velocity_std: 1e-30,
        initial_acceleration_std: 1e-30,
        measurement_std_m: 1e-12,
        jerk_density: 1e-30,
        gate_chi2: None,
        maneuver_gain: 0.0,
        ..UkfParams::default()
    }
    .check()
    .unwrap();
    for k in 0..50 {
        let t = k as f64 * DT;
        f.update(t, &Vector3::new(k as f64 * 1e-3, 0.0, 0.0))
            .unwrap();
        assert!(f.state().iter().all(|x| x.is_finite()));
    }
    let c = f.covariance();
    assert!((c - c.transpose()).amax() == 0.0);
}

#[test]
fn fingertip_kf_velocity_decays_with_alpha() {
    let mut f = FingertipKfParams {
        alpha: 0.9,
        ..FingertipKfParams::default()
    }
    .check()
    .unwrap();
    for k in 0..60 {
        let t = k as f64 * DT;
        f.update(t, &Vector3::new(0.3 * t, 0.0, 0.0)).unwrap();
    }
    let v = f.velocity().x;
    assert!(v > 0.1 && v < 0.35, "velocity {v}");
    // then the hand stops: the estimate settles at the stop
    for k in 60..240 {
        let t = k as f64 * DT;
        f.update(t, &Vector3::new(0.3 * 59.0 * DT, 0.0, 0.0))
            .unwrap();
    }
    assert!(f.velocity().norm() < 1e-3);
}

#[test]
fn euler_conversion_matches_eq_31_and_propagation_eq_34() {
    for (r, p, y) in [(0.1, 0.2, 0.3), (-1.0, 0.5, 2.5), (3.0, -1.2, -2.0)] {
        let a = quaternion_from_euler(r, p, y);
        let b = UnitQuaternion::from_euler_angles(r, p, y);
        assert!(a.angle_to(&b) < 1e-12);
    }
    // eq 34 over many small steps approaches the exact rotation
    let w = Vector3::new(0.5, -1.0, 2.0);
    let mut q = UnitQuaternion::identity();
    for _ in 0..1000 {
        q = propagate_quaternion(&q, &w, 0.001);
    }
    let exact = UnitQuaternion::from_scaled_axis(w * 1.0);
    assert!(q.angle_to(&exact) < 1e-3, "{}", q.angle_to(&exact));
}

#[test]
fn particle_filter_follows_a_turning_hand() {
    let mut pf = ParticleParams::default().check().unwrap();
    let w = Vector3::new(0.0, 0.0, 1.0); // 57 deg/s about z
    let mut err = 0.0;
    let n = 180;
    for k in 0..n {
        let t = k as f64 * DT;
        let truth = UnitQuaternion::from_scaled_axis(w * t);
        let e = pf
            .update(
                t,
                &OrientationInput {
                    measured: Some(truth),
                    ..OrientationInput::default()
                },
            )
            .unwrap();
        if k > 90 {
            err += e.angle_to(&truth).powi(2);
        }
    }
    let rms = (err / 89.0).sqrt().to_degrees();
    assert!(rms < 1.0, "rms {rms} deg");
    assert!(pf.resamples() > 100);
}

#[test]
fn particle_filter_finds_tilt_from_imu_evidence_alone() {
    // Eq 35-37: a still hand, tilted 25 deg; only the palm accelerometer is given.
    let g = Vector3::new(0.0, -9.81, 0.0);
    let truth = UnitQuaternion::from_euler_angles(0.44, 0.0, 0.1);
    let body_accel = truth.inverse() * (-g); // specific force of a still hand
    let mut pf = ParticleParams {
        init_spread_rad: 0.5,
        process_std: 0.3,
        period_s: 0.1,
        ..ParticleParams::default()
    }
    .check()
    .unwrap();
    pf.initialize(0.0, &UnitQuaternion::identity()).unwrap();
    let up = Vector3::new(0.0, 1.0, 0.0);
    let tilt_err = |q: &UnitQuaternion<f64>| {
        (q.inverse() * up)
            .angle(&(truth.inverse() * up))
            .to_degrees()
    };
    let before = tilt_err(&pf.estimate());
    for k in 1..=360 {
        let t = k as f64 * DT;
        let imu = ImuEvidence {
            body_accel,
            kf_position: Vector3::new(0.0, 1.0, -0.3),
            kf_velocity: Vector3::zeros(),
        };
        pf.update(
            t,
            &OrientationInput {
                measured: None,
                angular_velocity: Some(Vector3::zeros()),
                imu: Some(imu),
            },
        )
        .unwrap();
    }
    let after = tilt_err(&pf.estimate());
    assert!(before > 20.0);
    assert!(after < 5.0, "tilt error {after} deg (was {before})");
}

#[test]
fn head_motion_paper_mode_flags_head_induced_motion_only() {
    let mut det = HeadMotionParams::hand_velocity().check().unwrap();
    // hand moving, tracker agrees with the IMU: not flagged
    let v = Vector3::new(0.2, 0.0, 0.0);
    let mut flagged = 0;
    for k in 0..90 {
        let t = k as f64 * DT;
        let s = det.push(t, &(v * t), &v).unwrap();
        flagged += s.flagged as u32;
    }
    assert_eq!(flagged, 0);
    // hand still, head moves: the tracker sees motion the IMU does not
    let mut det = HeadMotionParams::hand_velocity().check().unwrap();
    let mut last = None;
    for k in 0..90 {
        let t = k as f64 * DT;
        last = Some(
            det.push(t, &(Vector3::new(-0.3, 0.0, 0.1) * t), &Vector3::zeros())
                .unwrap(),
        );
    }
    let s = last.unwrap();
    assert!(s.flagged);
    assert!(s.r2.unwrap() < 0.5);
    assert_eq!(s.substitute_velocity, Some([0.0, 0.0, 0.0]));
}

/// Head velocity of a 1 s bump starting at t = 1 s (sin^2 profile, `peak` at its middle).
fn head_bump(t: f64, peak: Vector3<f64>) -> Vector3<f64> {
    if (1.0..2.0).contains(&t) {
        peak * (std::f64::consts::PI * (t - 1.0)).sin().powi(2)
    } else {
        Vector3::zeros()
    }
}

#[test]
fn head_motion_webxr_mode_flags_drift_that_moves_with_the_head() {
    let mut det = HeadMotionParams::headset_velocity().check().unwrap();
    let mut flagged_still = 0;
    let mut flagged_moving = 0;
    let mut drift = Vector3::zeros();
    for k in 0..270 {
        let t = k as f64 * DT;
        // head: still for 1 s, then a 1 s sideways bump, then still
        let vh = head_bump(t, Vector3::new(0.4, 0.0, 0.1));
        drift += vh * 0.2 * DT;
        let s = det
            .push(t, &(Vector3::new(0.0, 1.0, -0.4) + drift), &vh)
            .unwrap();
        if (1.0..2.0).contains(&t) {
            flagged_moving += s.flagged as u32;
        } else if t < 1.0 {
            flagged_still += s.flagged as u32;
        }
    }
    assert_eq!(flagged_still, 0);
    assert!(flagged_moving > 20, "{flagged_moving}");
}

/// A still hand, the head moving sideways for 1 s with 20 % of its motion leaking into the
/// joints (relaxing after the head stops): returns the largest output error while the head
/// moves and after it, and the largest offset the pipeline took off the joints.
fn webxr_pipeline_under_head_motion(params: &PipelineParams, coupling: f64) -> (f64, f64, f64) {
    let mut pipe = params.check().unwrap();
    let hand = Vector3::new(0.0, 1.0, -0.4);
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let mut drift = Vector3::zeros();
    let (mut during, mut after, mut offset) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..450 {
        let t = k as f64 * DT;
        let moving = (1.0..2.0).contains(&t);
        let vh = head_bump(t, Vector3::new(0.4, 0.0, 0.1));
        drift += vh * coupling * DT
            - if moving {
                Vector3::zeros()
            } else {
                drift * (DT / 0.5)
            };
        let out = pipe
            .push(&PalmSample {
                head_velocity: Some(vh),
                ..PalmSample::new(t, hand + drift, q)
            })
            .unwrap();
        let err = (out.position - hand).norm();
        if moving {
            during = during.max(err);
        } else if t >= 4.0 {
            after = after.max(err);
        }
        offset = offset.max(pipe.head_offset().norm());
    }
    (during, after, offset)
}

#[test]
fn webxr_pipeline_takes_head_coupled_drift_off_the_hand() {
    let with = PipelineParams::default();
    let without = PipelineParams {
        head_motion: None,
        ..PipelineParams::default()
    };
    let (d_with, a_with, off) = webxr_pipeline_under_head_motion(&with, 0.2);
    let (d_without, a_without, off0) = webxr_pipeline_under_head_motion(&without, 0.2);
    // the joints drift 0.2 * 0.21 m = 4.1 cm with the head; the compensated output much less
    assert!(d_without > 0.035, "{d_without}");
    assert!(d_with < 0.5 * d_without, "{d_with} vs {d_without}");
    assert!(off > 0.01 && off <= with.head_max_offset_m, "{off}");
    assert_eq!(off0, 0.0);
    // once the head is still the offset is released with the runtime's own recovery
    assert!(a_with < 0.003 && a_without < 0.003, "{a_with} {a_without}");
    // the cap bounds what the compensation may take off
    let capped = PipelineParams {
        head_max_offset_m: 0.005,
        ..PipelineParams::default()
    };
    let (_, _, off_c) = webxr_pipeline_under_head_motion(&capped, 0.2);
    assert!(off_c <= 0.005 + 1e-12, "{off_c}");
    // perfectly compensated joints: nothing (or next to nothing) is taken off
    let (d_clean, _, _) = webxr_pipeline_under_head_motion(&with, 0.0);
    assert!(d_clean < 0.002, "{d_clean}");
}

#[test]
fn a_slow_stream_is_followed_not_held() {
    // 10 Hz samples (every gap longer than coast_after_s): a step of the hand is reached
    for hz in [10.0, 15.0, 30.0] {
        let mut pipe = PipelineParams::default().check().unwrap();
        let q = UnitQuaternion::identity();
        let dt = 1.0 / hz;
        let mut last = Vector3::zeros();
        let mut blended = false;
        for k in 0..(hz as usize * 4) {
            let x = if k as f64 * dt >= 1.0 { 0.05 } else { 0.0 };
            let out = pipe
                .push(&PalmSample::new(
                    k as f64 * dt,
                    Vector3::new(x, 1.2, -0.4),
                    q,
                ))
                .unwrap();
            blended |= out.flags.blending;
            last = out.position;
        }
        if dt > PipelineParams::default().coast_after_s {
            assert!(blended, "{hz} Hz: gaps over coast_after_s are blended");
        }
        assert!(
            (last - Vector3::new(0.05, 1.2, -0.4)).norm() < 0.0005,
            "{hz} Hz: output {last:?}"
        );
    }
}

#[test]
fn a_dropout_shorter_than_lost_fades_in_from_the_held_pose() {
    let p0 = Vector3::new(0.0, 1.0, -0.4);
    let (mut pipe, t) = still_pipeline_at(p0, 1.0);
    let held = pipe.poll(t).unwrap().position;
    // 0.3 s without samples (coasting, not lost), then the hand 3 cm away
    let p1 = p0 + Vector3::new(0.03, 0.0, 0.0);
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let first = pipe.push(&PalmSample::new(t + 0.3, p1, q)).unwrap();
    assert!(first.flags.blending && !first.flags.reinitialized);
    assert!(
        (first.position - held).norm() < 1e-9,
        "{:?}",
        first.position
    );
    let mut last = first.position;
    for k in 1..60 {
        last = pipe
            .push(&PalmSample::new(t + 0.3 + k as f64 * DT, p1, q))
            .unwrap()
            .position;
    }
    assert!((last - p1).norm() < 0.0005, "{last:?}");
}

#[test]
fn a_brisk_reach_is_followed_not_gated() {
    // 20 cm in 0.3 s (minimum jerk: 1.25 m/s and 13 m/s^2 at the peaks), 60 Hz
    let mj = |u: f64| {
        let u = u.clamp(0.0, 1.0);
        u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
    };
    let q = UnitQuaternion::identity();
    let run = |params: &PipelineParams| {
        let mut pipe = params.check().unwrap();
        let (mut worst, mut rejected) = (0.0f64, 0);
        for k in 0..180 {
            let t = k as f64 / 60.0;
            let x = 0.2 * mj((t - 1.0) / 0.3);
            let out = pipe
                .push(&PalmSample::new(t, Vector3::new(x, 1.2, -0.4), q))
                .unwrap();
            worst = worst.max((out.position.x - x).abs());
            rejected += u32::from(out.flags.rejected_jump);
        }
        (worst, rejected)
    };
    let (worst, rejected) = run(&PipelineParams::default());
    assert!(
        worst < 0.005 && rejected == 0,
        "{worst} m, {rejected} rejected"
    );
    // the bank without its brisk-reach mode (and without the pipeline's manoeuvre rule,
    // which would take the gated samples for the hand after two) took the reach for a jump
    let mut three = PipelineParams::default();
    three.ukf.modes.truncate(3);
    three.manoeuvre_max_speed_m_s = 0.0;
    let (worst3, rejected3) = run(&three);
    assert!(
        worst3 > 0.05 && rejected3 > 0,
        "{worst3} m, {rejected3} rejected"
    );
}

fn still_pipeline_at(p: Vector3<f64>, until: f64) -> (farhand_perception::OperatorPipeline, f64) {
    let mut pipe = PipelineParams::default().check().unwrap();
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let mut t = 0.0;
    while t < until {
        pipe.push(&PalmSample::new(t, p, q)).unwrap();
        t += DT;
    }
    (pipe, t)
}

#[test]
fn hand_leaving_view_holds_then_blends_without_a_jump() {
    let p0 = Vector3::new(0.0, 1.0, -0.4);
    let (mut pipe, mut t) = still_pipeline_at(p0, 1.0);
    let held = pipe.poll(t).unwrap().position;
    // no samples for 1 s: coasting, then lost; the pose is held
    let o = pipe.poll(t + 0.1).unwrap();
    assert_eq!(o.state, TrackState::Coasting);
    assert!((o.position - held).norm() < 1e-12);
    let o = pipe.poll(t + 1.0).unwrap();
    assert_eq!(o.state, TrackState::Lost);
    assert!((o.position - held).norm() < 1e-12);
    t += 1.0;
    // re-acquired 20 cm away: the output starts at the held pose and blends over
    let p1 = p0 + Vector3::new(0.2, 0.0, 0.0);
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let mut prev = held;
    let mut max_step = 0.0f64;
    let mut first = true;
    for _ in 0..60 {
        t += DT;
        let o = pipe.push(&PalmSample::new(t, p1, q)).unwrap();
        if first {
            assert!(o.flags.reinitialized);
            first = false;
        }
        max_step = max_step.max((o.position - prev).norm());
        prev = o.position;
    }
    assert!((prev - p1).norm() < 1e-6, "did not reach the new pose");
    // 0.2 m over a 0.15 s smoothstep at 90 Hz: at most about 3 cm per frame, never 20 cm
    assert!(max_step < 0.035, "largest step {max_step}");
}

#[test]
fn a_single_glitch_does_not_move_the_output() {
    let p0 = Vector3::new(0.0, 1.0, -0.4);
    let (mut pipe, t) = still_pipeline_at(p0, 1.0);
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let o = pipe
        .push(&PalmSample::new(t, p0 + Vector3::new(0.0, 0.06, 0.0), q))
        .unwrap();
    assert!(o.flags.rejected_jump);
    assert!((o.position - p0).norm() < 1e-3);
    let o = pipe.push(&PalmSample::new(t + DT, p0, q)).unwrap();
    assert!((o.position - p0).norm() < 1e-3);
    // a low-confidence sample counts as missing
    let mut s = PalmSample::new(t + 2.0 * DT, p0 + Vector3::new(0.1, 0.0, 0.0), q);
    s.confidence = 0.1;
    let o = pipe.push(&s).unwrap();
    assert!(o.flags.low_confidence);
    assert!((o.position - p0).norm() < 1e-3);
    // raw and filtered are both in the output
    assert_eq!(o.raw.map(|r| r.position), Some(s.position));
    // non-finite input is an error, not a panic
    let bad = PalmSample::new(t + 3.0 * DT, Vector3::new(f64::NAN, 0.0, 0.0), q);
    assert!(pipe.push(&bad).is_err());
}

/// Palm on a semicircle of radius 10 cm at angle `theta`.
fn on_semicircle(theta: f64) -> Vector3<f64> {
    Vector3::new(0.1 * theta.cos(), 1.2 + 0.1 * theta.sin(), -0.4)
}

/// Distance from `p` to the semicircle of [`on_semicircle`].
fn off_semicircle(p: &Vector3<f64>) -> f64 {
    (0..=2000)
        .map(|i| (on_semicircle(std::f64::consts::PI * f64::from(i) / 2000.0) - p).norm())
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_sharp_reversal_is_followed_not_extrapolated() {
    // Back and forth along the semicircle once a second (0.63 m/s, turning round at each
    // end from one frame to the next), 60 Hz with every 13th frame three frames late, as a
    // stalled client sends: the gate rejects the samples after each turn, which a filter
    // that extrapolates while it rejects follows 20 cm off the path.
    let params = PipelineParams {
        particle: None,
        ..PipelineParams::default()
    };
    let mut pipe = params.check().unwrap();
    let q = UnitQuaternion::identity();
    let step = 1.0 / 60.0;
    let mut t = 0.0;
    let mut worst = 0.0f64;
    let mut settled_worst = 0.0f64;
    let mut manoeuvres = 0;
    let mut stalled_at = 0.0;
    let mut checked = 0;
    for k in 0..600 {
        if k % 13 == 0 {
            t += 4.0 * step;
            stalled_at = t;
        } else {
            t += step;
        }
        let since = (t - 1.0f64).max(0.0);
        let theta = std::f64::consts::PI * (1.0 - (2.0 * since.fract() - 1.0).abs());
        let z = on_semicircle(theta);
        let o = pipe.push(&PalmSample::new(t, z, q)).unwrap();
        manoeuvres += usize::from(o.flags.reinitialized);
        worst = worst.max(off_semicircle(&o.position));
        // A quarter of a second after each turn the output is back on the hand (away from
        // the stalls, after which it fades in from the pose it held over the gap).
        let phase = (since * 2.0).fract();
        if since > 0.0 && (0.5..0.95).contains(&phase) && t - stalled_at > 0.17 {
            settled_worst = settled_worst.max((o.position - z).norm());
            checked += 1;
        }
    }
    assert!(
        worst < 0.02,
        "the output strayed {:.1} mm off the path",
        worst * 1e3
    );
    assert!(
        settled_worst < 0.002,
        "{:.2} mm behind the hand between turns",
        settled_worst * 1e3
    );
    assert!(checked > 20, "{checked}");
    assert!(manoeuvres > 0, "no turn was taken as a manoeuvre");
}

#[test]
fn a_glitch_that_persists_is_not_taken_for_a_manoeuvre() {
    // A hand moving at 0.4 m/s; the tracker puts it 2.5 cm ahead for three frames (as a
    // swapped or re-detected hand does), along its own direction of motion.
    let params = PipelineParams {
        particle: None,
        ..PipelineParams::default()
    };
    let mut pipe = params.check().unwrap();
    let q = UnitQuaternion::identity();
    // At rest, then 2 m/s^2 for 0.2 s, then 0.4 m/s.
    let hand = |t: f64| {
        let u = (t - 1.0).max(0.0);
        let x = if u < 0.2 {
            u * u
        } else {
            0.04 + 0.4 * (u - 0.2)
        };
        Vector3::new(x, 1.0, -0.4)
    };
    let mut worst = 0.0f64;
    let mut t = 0.0;
    for k in 0..270 {
        t = f64::from(k) * DT;
        let mut z = hand(t);
        if (200..203).contains(&k) {
            z.x += 0.025;
        }
        let o = pipe.push(&PalmSample::new(t, z, q)).unwrap();
        if (200..203).contains(&k) {
            assert!(o.flags.rejected_jump, "glitch sample {k} taken");
            assert!(
                !o.flags.reinitialized,
                "glitch sample {k} taken for a manoeuvre"
            );
        }
        worst = worst.max((o.position - hand(t)).norm());
    }
    assert!(t > 2.9);
    assert!(
        worst < 0.005,
        "the output moved {:.1} mm off the hand",
        worst * 1e3
    );
}

/// Flags per head-motion bump while the hand itself accelerates along x (0.5 m/s^2 over
/// the bump, a brisk stroke) and the head moves sideways; `coupling` of the head's motion
/// leaks into the world-fixed joints.
fn flags_with_accelerating_hand(params: &HeadMotionParams, coupling: f64) -> u32 {
    let mut det = params.check().unwrap();
    let mut flagged = 0;
    let mut drift = Vector3::zeros();
    for k in 0..270 {
        let t = k as f64 * DT;
        let bump = (1.0..2.0).contains(&t);
        let vh = head_bump(t, Vector3::new(0.0, 0.05, 0.3));
        drift += vh * coupling * DT;
        let u = (t - 1.0).clamp(0.0, 1.0);
        let hand = Vector3::new(0.25 * u * u, 1.0, -0.4);
        let s = det.push(t, &(hand + drift), &vh).unwrap();
        flagged += (bump && s.flagged) as u32;
    }
    flagged
}

#[test]
fn head_motion_webxr_mode_sees_weak_coupling_past_the_hands_own_motion() {
    let new = HeadMotionParams::headset_velocity();
    let plain = HeadMotionParams {
        detrend: false,
        r2_threshold: 0.25,
        ..HeadMotionParams::headset_velocity()
    };
    // 12 % of the head's motion in the joints: the detrended regression finds it, the
    // plain centred one loses it in the hand's own velocity change
    let caught = flags_with_accelerating_hand(&new, 0.12);
    assert!(caught > 10, "{caught}");
    assert_eq!(flags_with_accelerating_hand(&plain, 0.12), 0);
    // with perfect compensation the accelerating hand is not taken for head motion
    assert_eq!(flags_with_accelerating_hand(&new, 0.0), 0);
    // a fitted gain above 1 (more "coupling" than the head moved) is not head coupling
    assert_eq!(flags_with_accelerating_hand(&new, 1.5), 0);
    assert!(
        HeadMotionParams {
            max_gain: 0.0,
            ..HeadMotionParams::headset_velocity()
        }
        .check()
        .is_err()
    );
}

#[test]
fn without_the_particle_filter_the_measured_orientation_passes_gated() {
    let params = PipelineParams {
        particle: None,
        ..PipelineParams::default()
    };
    let mut pipe = params.check().unwrap();
    let p = Vector3::new(0.0, 1.0, -0.4);
    let mut t = 0.0;
    // A palm turning steadily about y, 0.5 rad/s: the output is the measurement itself.
    let mut q = UnitQuaternion::identity();
    for _ in 0..90 {
        q = UnitQuaternion::from_euler_angles(0.0, 0.5 * t, 0.0);
        let o = pipe.push(&PalmSample::new(t, p, q)).unwrap();
        assert!(
            o.orientation.angle_to(&q) < 1e-9,
            "{}",
            o.orientation.angle_to(&q)
        );
        t += DT;
    }
    // A flipped orientation for one frame is gated: the output keeps the last good one.
    let flipped = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0) * q;
    let o = pipe.push(&PalmSample::new(t, p, flipped)).unwrap();
    assert!(o.flags.rejected_orientation);
    assert!(o.orientation.angle_to(&q) < 1e-9);
    // One that persists is taken as real after max_consecutive_rejects frames.
    let mut last = o;
    let mut reinitialized = 0;
    for _ in 0..params.max_consecutive_rejects {
        t += DT;
        last = pipe.push(&PalmSample::new(t, p, flipped)).unwrap();
        reinitialized += u32::from(last.flags.reinitialized);
    }
    assert_eq!(reinitialized, 1);
    for _ in 0..30 {
        t += DT;
        last = pipe.push(&PalmSample::new(t, p, flipped)).unwrap();
    }
    assert!(last.orientation.angle_to(&flipped) < 1e-9);
}

#[test]
fn two_hands_in_turn_after_a_dropout_never_swing_the_output() {
    // A tracker swapping the hands' labels as they come back into view: the right hand's
    // filter gets the right palm and, on every other frame, the left one, 40 cm away.
    let params = PipelineParams {
        particle: None,
        ..PipelineParams::default()
    };
    let q = UnitQuaternion::identity();
    let right = Vector3::new(0.2, 1.2, -0.4);
    let left = Vector3::new(-0.2, 1.2, -0.4);
    for gap in [0.0, 0.15, 0.6] {
        let mut f = params.check().unwrap();
        let mut t = 0.0;
        for _ in 0..90 {
            t += DT;
            f.push(&PalmSample::new(t, right, q)).unwrap();
        }
        t += gap;
        let (mut prev, mut worst, mut crossings) = (right, 0.0f64, 0);
        for i in 0..180 {
            t += DT;
            let p = if i < 90 && i % 2 == 1 { left } else { right };
            let o = f.push(&PalmSample::new(t, p, q)).unwrap();
            worst = worst.max((o.position - prev).norm());
            if (o.position.x > 0.0) != (prev.x > 0.0) {
                crossings += 1;
            }
            prev = o.position;
        }
        // (before: after a gap of 0.15 s the young track restarted on every frame, and the
        // output swung 400 mm a frame: 88 crossings). Now it stays with one hand, or goes
        // over to the other once, faded in, and back once the labels settle.
        assert!(worst < 0.06, "gap {gap} s: a step of {:.0} mm", worst * 1e3);
        assert!(crossings <= 2, "gap {gap} s: {crossings} crossings");
        assert!((prev - right).norm() < 1e-3);
    }
}

#[test]
fn a_burst_of_samples_microseconds_apart_does_not_wind_up_the_turning_rate() {
    let q0 = UnitQuaternion::identity();
    let q1 = UnitQuaternion::from_euler_angles(0.0, 0.5, 0.0);
    let measured = |q| OrientationInput {
        measured: Some(q),
        ..OrientationInput::default()
    };
    let mut pf = ParticleParams::default().check().unwrap();
    pf.initialize(0.0, &q0).unwrap();
    let mut t = 0.0;
    for _ in 0..2000 {
        t += 1e-6;
        pf.update(t, &measured(q1)).unwrap();
    }
    // (before: 319 rad/s, and the estimate still circling 2 rad off a second later)
    assert!(
        pf.angular_velocity().norm() < 5.0,
        "{}",
        pf.angular_velocity().norm()
    );
    let mut err = 0.0;
    for _ in 0..90 {
        t += DT;
        err = pf.update(t, &measured(q1)).unwrap().angle_to(&q1);
    }
    assert!(err < 0.1, "{err} rad off after a second");
}
