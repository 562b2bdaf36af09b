//! The desktop orbit camera and the mouse ray onto the hand plane.
//!
//! ```text
//!   yaw/pitch/distance around a target --view()--> view matrix (right-handed, y up)
//!   mouse (pixels) --ray()--> client-space ray --on_plane(y)--> hand position
//! ```

use glam::{Mat4, Vec2, Vec3, Vec4Swizzles};

/// An orbit camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orbit {
    /// Point looked at.
    pub target: Vec3,
    /// Rotation about y, radians (0: looking along -z from +z).
    pub yaw: f32,
    /// Elevation, radians.
    pub pitch: f32,
    /// Distance from the target, metres.
    pub distance: f32,
    /// Vertical field of view, radians.
    pub fov_y: f32,
}

impl Default for Orbit {
    /// Behind and above the operator's position, looking at the robot.
    fn default() -> Self {
        Orbit {
            target: Vec3::new(0.0, 1.15, -0.3),
            yaw: 0.9,
            pitch: 0.35,
            distance: 1.9,
            fov_y: 50f32.to_radians(),
        }
    }
}

impl Orbit {
    /// Eye position.
    pub fn eye(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        self.target + self.distance * Vec3::new(sy * cp, sp, cy * cp)
    }

    /// View matrix.
    pub fn view(&self) -> Mat4 {
        Mat4::look_at_rh(self.eye(), self.target, Vec3::Y)
    }

    /// Projection for an aspect ratio (wgpu depth range 0..1).
    pub fn projection(&self, aspect: f32) -> Mat4 {
        Mat4::perspective_rh(self.fov_y, aspect.max(1e-3), 0.05, 50.0)
    }

    /// Rotates by a mouse drag of `d` pixels.
    pub fn drag(&mut self, d: Vec2) {
        self.yaw -= d.x * 0.008;
        self.pitch = (self.pitch + d.y * 0.008).clamp(-1.2, 1.45);
    }

    /// Zooms by a wheel delta.
    pub fn zoom(&mut self, delta: f32) {
        self.distance = (self.distance * (1.0 + delta * 0.001)).clamp(0.3, 10.0);
    }

    /// The ray through pixel `p` of a `size` viewport: origin and unit direction.
    pub fn ray(&self, p: Vec2, size: Vec2) -> (Vec3, Vec3) {
        let ndc = Vec2::new(2.0 * p.x / size.x - 1.0, 1.0 - 2.0 * p.y / size.y);
        let inv = (self.projection(size.x / size.y) * self.view()).inverse();
        let near = inv * ndc.extend(0.0).extend(1.0);
        let far = inv * ndc.extend(1.0).extend(1.0);
        let a = near.xyz() / near.w;
        let b = far.xyz() / far.w;
        (a, (b - a).normalize())
    }
}

/// Where a ray meets the horizontal plane `y = height`, if in front of the origin.
pub fn on_plane(origin: Vec3, dir: Vec3, height: f32) -> Option<Vec3> {
    if dir.y.abs() < 1e-6 {
        return None;
    }
    let t = (height - origin.y) / dir.y;
    (t > 0.0 && t.is_finite()).then(|| origin + dir * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_ray_hits_the_target() {
        let c = Orbit::default();
        let (o, d) = c.ray(Vec2::new(400.0, 300.0), Vec2::new(800.0, 600.0));
        let hit = on_plane(o, d, c.target.y).unwrap();
        assert!((hit - c.target).length() < 1e-3, "{hit:?}");
    }

    #[test]
    fn drag_clamps_pitch_and_zoom_clamps_distance() {
        let mut c = Orbit::default();
        c.drag(Vec2::new(0.0, 1e6));
        assert!(c.pitch <= 1.45);
        c.zoom(1e9);
        assert_eq!(c.distance, 10.0);
        assert!(on_plane(Vec3::ZERO, Vec3::X, 1.0).is_none());
        assert!(
            on_plane(Vec3::ZERO, Vec3::NEG_Y, 1.0).is_none(),
            "behind the ray"
        );
    }
}
