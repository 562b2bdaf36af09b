//! Small unit-quaternion helpers shared by the orientation filters.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Rotation vector (axis * angle, angle in [0, pi]) of the shortest rotation from `a` to `b`.
pub(crate) fn rotvec_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Vector3<f64> {
    log(&(a.inverse() * b))
}

/// Logarithm of a unit quaternion as a rotation vector, choosing the short way round.
pub(crate) fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    if s < 1e-12 {
        // small-angle limit: 2 * v / w
        return v * (2.0 / w.max(1e-300));
    }
    v * (2.0 * s.atan2(w) / s)
}

/// Exponential of a rotation vector.
pub(crate) fn exp(r: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*r)
}

/// Angle (rad, in [0, pi]) between two orientations.
pub(crate) fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let d = a.coords.dot(&b.coords).abs().min(1.0);
    2.0 * d.acos()
}

/// `q` or `-q`, whichever is on the same hemisphere as `reference` (same rotation).
pub(crate) fn align(q: &UnitQuaternion<f64>, reference: &UnitQuaternion<f64>) -> Quaternion<f64> {
    if q.coords.dot(&reference.coords) < 0.0 {
        -q.into_inner()
    } else {
        q.into_inner()
    }
}

/// Moves `from` towards `to` by fraction `t` along the shortest arc (a slerp that never panics).
pub(crate) fn slerp(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    t: f64,
) -> UnitQuaternion<f64> {
    from * exp(&(rotvec_between(from, to) * t))
}

/// Renormalises, falling back to identity if the quaternion collapsed.
pub(crate) fn normalize_or_identity(q: Quaternion<f64>) -> UnitQuaternion<f64> {
    let n = q.norm();
    if n.is_finite() && n > 1e-12 {
        UnitQuaternion::new_unchecked(q / n)
    } else {
        UnitQuaternion::identity()
    }
}

/// Whether all four components are finite.
pub(crate) fn is_finite(q: &UnitQuaternion<f64>) -> bool {
    q.coords.iter().all(|c| c.is_finite())
}

/// Whether all three components are finite.
pub(crate) fn vec_finite(v: &Vector3<f64>) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// A position the filters take: finite and within [`crate::MAX_POSITION_M`].
pub(crate) fn check_position(v: &Vector3<f64>, what: &'static str) -> crate::Result<()> {
    if !vec_finite(v) {
        return Err(crate::PerceptionError::NonFinite { what });
    }
    if v.amax() > crate::MAX_POSITION_M {
        return Err(crate::PerceptionError::TooLarge {
            what,
            limit: crate::MAX_POSITION_M,
        });
    }
    Ok(())
}
