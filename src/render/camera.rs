//! Perspective cameras: arbitrary look-at cameras and TRELLIS's Hammersley view scheme.
//!
//! TRELLIS (trellis.md §2.3) places view i of N at pitch θ and yaw φ from a Hammersley sequence with
//! a per-object offset (o0, o1), at radius 2 with a 40° field of view, looking at the origin. TRELLIS is
//! Blender Z-up, where the eye is (r cosφ cosθ, r sinφ cosθ, r sinθ); glTF/Rigel is +Y up and Blender's
//! glTF importer maps (x, y, z)_gltf to (x, -z, y)_blender, so in Rigel's frame the eye is
//! (r cosφ cosθ, r sinθ, -r sinφ cosθ) with +Y up: the same views of the same object.

use super::RenderError;
use glam::{Mat3, Mat4, Vec2, Vec3, Vec4};
use rigel_kernels::raster::Projection;
use rigel_kernels::shade::EyeDirections;

/// Largest image side accepted.
pub const MAX_IMAGE_SIDE: u32 = 16384;
/// TRELLIS's camera distance from the origin.
pub const TRELLIS_RADIUS: f32 = 2.0;
/// TRELLIS's field of view, degrees.
pub const TRELLIS_FOV_DEGREES: f32 = 40.0;

/// A pinhole camera with its image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    /// View matrix (world to camera; the camera looks down its -Z, +Y up).
    pub world_to_camera: Mat4,
    /// Full field of view across the larger image side, radians.
    pub fov: f32,
    pub width: u32,
    pub height: u32,
    /// Near clipping distance along the view axis.
    pub near: f32,
    /// Focal length in pixels: 0.5 * max(width, height) / tan(fov / 2).
    pub focal: f32,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` giving the image's upward direction.
    pub fn look_at(
        eye: Vec3,
        target: Vec3,
        up: Vec3,
        fov_degrees: f32,
        width: u32,
        height: u32,
    ) -> Result<Camera, RenderError> {
        check_image_size(width, height)?;
        if !(eye.is_finite() && target.is_finite() && up.is_finite()) {
            return Err(RenderError::BadCamera("eye, target and up must be finite"));
        }
        let forward = target - eye;
        if forward.length_squared() == 0.0
            || forward.cross(up).length_squared() <= 1e-12 * forward.length_squared() * up.length_squared()
        {
            return Err(RenderError::BadCamera("eye equals target, or up is parallel to the view direction"));
        }
        if !(fov_degrees > 0.0 && fov_degrees < 179.0) {
            return Err(RenderError::BadCamera("field of view must be in (0, 179) degrees"));
        }
        let fov = fov_degrees.to_radians();
        let focal = 0.5 * width.max(height) as f32 / (0.5 * fov).tan();
        // Near plane scaled to the distance so depth precision follows the scene.
        let near = 1e-3 * forward.length();
        // Camera basis: right s, up u, back -f (OpenGL view matrix).
        let f = forward.normalize();
        let s = f.cross(up).normalize();
        let u = s.cross(f);
        let world_to_camera = Mat4::from_cols(
            Vec4::new(s.x, u.x, -f.x, 0.0),
            Vec4::new(s.y, u.y, -f.y, 0.0),
            Vec4::new(s.z, u.z, -f.z, 0.0),
            Vec4::new(-s.dot(eye), -u.dot(eye), f.dot(eye), 1.0),
        );
        Ok(Camera { eye, world_to_camera, fov, width, height, near, focal })
    }

    /// Camera-to-world matrix (TRELLIS's `transform_matrix`, OpenGL convention).
    pub fn camera_to_world(&self) -> Mat4 {
        self.world_to_camera.inverse()
    }

    /// Pixel position (x right, y down, continuous) and view depth of a world point; `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<(Vec2, f32)> {
        let projection = self.projection();
        let [x, y, _, depth] = projection.camera_point(projection.to_camera(p.to_array()));
        (depth > self.near).then(|| (Vec2::new(x, y), depth))
    }

    /// The directions from what each pixel sees back to the eye (the headlight's): pixel centre
    /// (x, y) looks along the camera-space ray `((x - w/2) / f, -(y - h/2) / f, -1)`, so its reverse in
    /// world space is `back + x * (-right / f) + y * (up / f) + (right w/2 - up h/2) / f`.
    pub(crate) fn eye_directions(&self) -> EyeDirections {
        // The view matrix's rotation is orthonormal: its transpose's columns are the camera's axes.
        let axes = Mat3::from_mat4(self.world_to_camera).transpose();
        let (right, up, back) = (axes.x_axis, axes.y_axis, axes.z_axis);
        let per_column = -right / self.focal;
        let per_row = up / self.focal;
        let at_origin = back - per_column * (0.5 * self.width as f32) - per_row * (0.5 * self.height as f32);
        EyeDirections {
            at_origin: at_origin.to_array(),
            per_column: per_column.to_array(),
            per_row: per_row.to_array(),
        }
    }

    /// The camera as the rasteriser's projection reads it (the same arithmetic as [`Camera::project`]).
    pub fn projection(&self) -> Projection {
        let m = self.world_to_camera.transpose();
        Projection {
            rows: [m.x_axis.to_array(), m.y_axis.to_array(), m.z_axis.to_array()],
            focal: self.focal,
            centre: [0.5 * self.width as f32, 0.5 * self.height as f32],
        }
    }
}

/// Image sides must be 1 to [`MAX_IMAGE_SIDE`] pixels.
pub(crate) fn check_image_size(width: u32, height: u32) -> Result<(), RenderError> {
    let side = 1..=MAX_IMAGE_SIDE;
    if side.contains(&width) && side.contains(&height) {
        Ok(())
    } else {
        Err(RenderError::BadSize { width, height, max: MAX_IMAGE_SIDE })
    }
}

/// Van der Corput radical inverse in base 2.
fn radical_inverse_base2(i: u32) -> f64 {
    i.reverse_bits() as f64 / 4_294_967_296.0
}

/// TRELLIS pitch and yaw (radians) of view `i` of `count` with the per-object offset.
pub fn hammersley_pitch_yaw(i: u32, count: u32, offset: Vec2) -> (f64, f64) {
    let u = i as f64 / count as f64 + offset.x as f64 / count as f64;
    let v = radical_inverse_base2(i) + offset.y as f64;
    let u = if u < 0.25 { 2.0 * u } else { 2.0 / 3.0 * u + 1.0 / 3.0 };
    let pitch = (1.0 - 2.0 * u).clamp(-1.0, 1.0).acos() - std::f64::consts::FRAC_PI_2;
    (pitch, std::f64::consts::TAU * v)
}

/// The TRELLIS feature-view cameras: `count` Hammersley views at radius 2, FoV 40°, square `size`
/// images, looking at the origin with +Y up. `offset` is TRELLIS's per-object (o0, o1) in [0, 1)^2.
pub fn hammersley_cameras(count: u32, offset: Vec2, size: u32) -> Result<Vec<Camera>, RenderError> {
    (0..count)
        .map(|i| {
            let (pitch, yaw) = hammersley_pitch_yaw(i, count, offset);
            let r = TRELLIS_RADIUS as f64;
            let eye = Vec3::new(
                (r * yaw.cos() * pitch.cos()) as f32,
                (r * pitch.sin()) as f32,
                (-r * yaw.sin() * pitch.cos()) as f32,
            );
            // A view straight above or below the origin looks along +Y; +Z then serves as up.
            let up = if eye.x.abs() + eye.z.abs() < 1e-6 { Vec3::Z } else { Vec3::Y };
            Camera::look_at(eye, Vec3::ZERO, up, TRELLIS_FOV_DEGREES, size, size)
        })
        .collect()
}
