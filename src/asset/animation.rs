//! Animation clips in the data model: glTF-style keyframe channels, each driving one joint's translation,
//! rotation or scale.
//!
//! Frame: a channel's values are the joint's local transform relative to its parent joint (model space for
//! a root) in the frames the rest pose defines, i.e. the local transform the glTF exporter writes for the
//! joint (parent rest frame^-1 * joint rest frame, no scale at rest). Properties a clip leaves out stay at
//! that rest value. The importer re-expresses a file's node-local channels in this frame (bit for bit
//! unchanged when the file's node frames are the rest frames, as in most files).
//!
//! Shapes, as glTF samplers store them: `times` [K] seconds, finite and strictly increasing; `values`
//! [K * width] (width 3 for translation and scale, 4 for an x, y, z, w rotation quaternion) or, for
//! CUBICSPLINE, [K * 3 * width] (in-tangent, value, out-tangent per key).
//!
//! Sampling ([`Channel::sample`], [`Animation::local_transforms`]) follows glTF 2.0 section 3.11: values are
//! clamped to the first and last key, LINEAR rotations slerp, every sampled rotation is normalised.

use super::Skeleton;
use glam::{Mat4, Quat, Vec3};

/// One named clip.
#[derive(Clone, Debug, PartialEq)]
pub struct Animation {
    pub name: String,
    pub channels: Vec<Channel>,
}

/// The keys of one joint property.
#[derive(Clone, Debug, PartialEq)]
pub struct Channel {
    /// Index into the skeleton's joints.
    pub joint: usize,
    pub property: Property,
    pub interpolation: Interpolation,
    pub times: Vec<f32>,
    pub values: Vec<f32>,
}

/// The joint property a channel drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Property {
    Translation,
    Rotation,
    Scale,
}

/// How values between keys are found (glTF 2.0 section 3.11).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    Step,
    Linear,
    CubicSpline,
}

impl Property {
    /// Floats per value: 3, or 4 for a quaternion.
    pub fn width(self) -> usize {
        match self {
            Property::Rotation => 4,
            Property::Translation | Property::Scale => 3,
        }
    }

    /// The glTF `target.path` name.
    pub fn gltf_name(self) -> &'static str {
        match self {
            Property::Translation => "translation",
            Property::Rotation => "rotation",
            Property::Scale => "scale",
        }
    }
}

impl Interpolation {
    /// Stored elements per key: 3 (in-tangent, value, out-tangent) for CUBICSPLINE, else 1.
    pub fn elements_per_key(self) -> usize {
        if self == Interpolation::CubicSpline {
            3
        } else {
            1
        }
    }

    /// The glTF sampler `interpolation` name.
    pub fn gltf_name(self) -> &'static str {
        match self {
            Interpolation::Step => "STEP",
            Interpolation::Linear => "LINEAR",
            Interpolation::CubicSpline => "CUBICSPLINE",
        }
    }
}

/// A map x -> offset + scale * (rotation * x) with a positive uniform scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f32,
    pub rotation: Quat,
    pub offset: Vec3,
}

/// Relative tolerance within which a matrix counts as a similarity, or as the identity.
const FRAME_TOLERANCE: f32 = 1e-5;

impl Similarity {
    pub const IDENTITY: Similarity = Similarity { scale: 1.0, rotation: Quat::IDENTITY, offset: Vec3::ZERO };

    /// The similarity `m` is, or `None` when it shears, mirrors or scales unevenly.
    pub fn from_mat4(m: Mat4) -> Option<Similarity> {
        let (scale, rotation, offset) = m.to_scale_rotation_translation();
        let mean = (scale.x + scale.y + scale.z) / 3.0;
        let rebuilt = Mat4::from_scale_rotation_translation(Vec3::splat(mean), rotation, offset);
        let size = m.to_cols_array().iter().fold(1f32, |a, v| a.max(v.abs()));
        let close = rebuilt.abs_diff_eq(m, FRAME_TOLERANCE * size);
        (mean > 0.0 && m.determinant() > 0.0 && close && rotation.is_finite()).then(|| Similarity {
            scale: mean,
            rotation: rotation.normalize(),
            offset,
        })
    }

    /// Whether the map moves nothing (to a relative 1e-5): channels then pass through untouched.
    pub fn is_identity(&self) -> bool {
        (self.scale - 1.0).abs() <= FRAME_TOLERANCE
            && self.rotation.abs_diff_eq(Quat::IDENTITY, FRAME_TOLERANCE)
            && self.offset.abs_diff_eq(Vec3::ZERO, FRAME_TOLERANCE * self.offset.length().max(1.0))
    }
}

impl Channel {
    /// Re-expresses the channel for a new parent frame: local' = frame * local. Exact for every
    /// interpolation, since the map is affine on translations and linear on quaternions: tangents take the
    /// linear part only. `scale_joint`: the frame's scale becomes the joint's (scale keys scale with it),
    /// else it belongs to the geometry (joint frames carry no scale, only translations grow).
    pub fn premultiply(&mut self, frame: &Similarity, scale_joint: bool) {
        let per_key = self.interpolation.elements_per_key();
        let width = self.property.width();
        for (e, value) in self.values.chunks_exact_mut(width).enumerate() {
            let is_tangent = per_key == 3 && e % 3 != 1;
            match self.property {
                Property::Translation => {
                    let moved = frame.scale * (frame.rotation * Vec3::from_slice(value));
                    let moved = if is_tangent { moved } else { moved + frame.offset };
                    value.copy_from_slice(&moved.to_array());
                }
                Property::Rotation => {
                    // Left multiplication by a fixed quaternion is linear: no normalisation of tangents.
                    let q = frame.rotation * Quat::from_slice(value);
                    value.copy_from_slice(&q.to_array());
                }
                Property::Scale if scale_joint => value.iter_mut().for_each(|v| *v *= frame.scale),
                Property::Scale => {}
            }
        }
    }

    /// Right-multiplies the local transform by a uniform scale `k`: only scale keys change.
    pub fn postscale(&mut self, k: f32) {
        if self.property == Property::Scale {
            self.values.iter_mut().for_each(|v| *v *= k);
        }
    }

    /// The channel's value at time `t`: `width` floats in a 4-array (x, y, z, w for a rotation, unit).
    pub fn sample(&self, t: f32) -> [f32; 4] {
        let width = self.property.width();
        let per_key = self.interpolation.elements_per_key();
        let element = |k: usize, e: usize| &self.values[(k * per_key + e) * width..][..width];
        let value = |k: usize| element(k, per_key / 2);
        let last = self.times.len() - 1;
        let mut out = [0.0; 4];
        if t <= self.times[0] || t >= self.times[last] {
            out[..width].copy_from_slice(value(if t <= self.times[0] { 0 } else { last }));
        } else {
            let k = self.times.partition_point(|&x| x <= t) - 1;
            let (t0, t1) = (self.times[k], self.times[k + 1]);
            let s = (t - t0) / (t1 - t0);
            let (a, b) = (value(k), value(k + 1));
            match self.interpolation {
                Interpolation::Step => out[..width].copy_from_slice(a),
                Interpolation::Linear if self.property == Property::Rotation => {
                    out = Quat::from_slice(a).slerp(Quat::from_slice(b), s).to_array();
                }
                Interpolation::Linear => (0..width).for_each(|i| out[i] = a[i] * (1.0 - s) + b[i] * s),
                Interpolation::CubicSpline => {
                    // Hermite basis; tangents are per second, hence the key interval d.
                    let (s2, s3, d) = (s * s, s * s * s, t1 - t0);
                    let (out_tangent, in_tangent) = (element(k, 2), element(k + 1, 0));
                    for i in 0..width {
                        out[i] = (2.0 * s3 - 3.0 * s2 + 1.0) * a[i]
                            + (s3 - 2.0 * s2 + s) * d * out_tangent[i]
                            + (-2.0 * s3 + 3.0 * s2) * b[i]
                            + (s3 - s2) * d * in_tangent[i];
                    }
                }
            }
        }
        if self.property == Property::Rotation {
            out = Quat::from_array(out).normalize().to_array();
        }
        out
    }

    /// Why the channel's arrays do not form valid keys, if they do not (for `joints` joints).
    pub fn invalid_reason(&self, joints: usize) -> Option<String> {
        let keys = self.times.len();
        let expected = keys * self.interpolation.elements_per_key() * self.property.width();
        if self.joint >= joints {
            Some(format!("targets joint {} of {joints}", self.joint))
        } else if keys == 0 {
            Some("has no keys".into())
        } else if self.values.len() != expected {
            Some(format!("has {} values for {keys} keys (expected {expected})", self.values.len()))
        } else if let Some(k) =
            (0..keys).find(|&k| !self.times[k].is_finite() || k > 0 && self.times[k] <= self.times[k - 1])
        {
            Some(format!("key time {k} ({}) is not finite and increasing", self.times[k]))
        } else if self.values.iter().any(|v| !v.is_finite()) {
            Some("has a non-finite value".into())
        } else {
            None
        }
    }
}

impl Animation {
    /// Every key time of the clip's channels, ascending, each once: the frames a clip is evaluated at.
    pub fn key_times(&self) -> Vec<f32> {
        let mut times: Vec<f32> = self.channels.iter().flat_map(|c| c.times.iter().copied()).collect();
        times.sort_by(f32::total_cmp);
        times.dedup();
        times
    }

    /// Every joint's local transform (relative to its parent's animated frame, model space for a root) at
    /// time `t`: the rest local transform with the properties the clip drives replaced by their samples.
    pub fn local_transforms(&self, skeleton: &Skeleton, t: f32) -> Vec<Mat4> {
        let joints = &skeleton.joints;
        let mut trs: Vec<(Vec3, Quat, Vec3)> = joints
            .iter()
            .map(|joint| {
                let rest = joint.rest_frame();
                let parent = joint.parent.and_then(|p| joints.get(p));
                let local = parent.map_or(rest, |p| p.rest_frame().inverse() * rest);
                let (scale, rotation, translation) = local.to_scale_rotation_translation();
                (translation, rotation, scale)
            })
            .collect();
        for channel in &self.channels {
            let Some((translation, rotation, scale)) = trs.get_mut(channel.joint) else { continue };
            let v = channel.sample(t);
            match channel.property {
                Property::Translation => *translation = Vec3::from_slice(&v),
                Property::Rotation => *rotation = Quat::from_array(v),
                Property::Scale => *scale = Vec3::from_slice(&v),
            }
        }
        trs.into_iter().map(|(t, r, s)| Mat4::from_scale_rotation_translation(s, r, t)).collect()
    }

    /// Renumbers channel joints by `new_index` (old joint -> new joint, `None`: dropped) and returns the
    /// names, from `names` (old indices), of joints whose channels were dropped.
    pub fn remap_joints(&mut self, new_index: &[Option<usize>], names: &[String]) -> Vec<String> {
        let mut dropped = Vec::new();
        self.channels.retain_mut(|c| match new_index.get(c.joint).copied().flatten() {
            Some(j) => {
                c.joint = j;
                true
            }
            None => {
                let name = names.get(c.joint).cloned().unwrap_or_else(|| format!("joint {}", c.joint));
                if !dropped.contains(&name) {
                    dropped.push(name);
                }
                false
            }
        });
        dropped
    }
}

/// `base`, or `base_2`, `base_3`, ... : the first not among `taken`.
pub(crate) fn unique_name(base: &str, taken: &[&str]) -> String {
    let mut name = base.to_string();
    let mut n = 1;
    while taken.contains(&name.as_str()) {
        n += 1;
        name = format!("{base}_{n}");
    }
    name
}

#[cfg(test)]
mod tests {
    use super::*;

    fn translation_channel(interpolation: Interpolation, values: Vec<f32>) -> Channel {
        let keys = values.len() / 3 / interpolation.elements_per_key();
        Channel {
            joint: 0,
            property: Property::Translation,
            interpolation,
            times: (0..keys).map(|k| k as f32).collect(),
            values,
        }
    }

    #[test]
    fn premultiply_moves_values_and_turns_tangents() {
        let frame = Similarity {
            scale: 2.0,
            rotation: Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
            offset: Vec3::X,
        };
        let mut c = translation_channel(Interpolation::CubicSpline, vec![1., 0., 0., 1., 0., 0., 1., 0., 0.]);
        c.premultiply(&frame, true);
        let v: Vec<f32> = c.values.iter().map(|x| (x * 1e4).round() / 1e4).collect();
        // Tangents: rotated and scaled only; the value also gets the offset.
        assert_eq!(v, [0., 2., 0., 1., 2., 0., 0., 2., 0.]);
    }

    #[test]
    fn similarity_rejects_uneven_scale_and_accepts_uniform() {
        let m = Mat4::from_scale_rotation_translation(Vec3::splat(0.01), Quat::from_rotation_y(0.3), Vec3::Y);
        let s = Similarity::from_mat4(m).unwrap();
        assert!((s.scale - 0.01).abs() < 1e-7 && !s.is_identity());
        assert!(Similarity::from_mat4(Mat4::from_scale(Vec3::new(1.0, 2.0, 1.0))).is_none());
        assert!(Similarity::from_mat4(Mat4::IDENTITY).unwrap().is_identity());
    }

    #[test]
    fn unique_name_skips_taken_names() {
        assert_eq!(unique_name("swing", &["walk"]), "swing");
        assert_eq!(unique_name("swing", &["swing", "swing_2"]), "swing_3");
    }
}
