//! Multiview feature lifting (TRELLIS §2.3-2.4, Rigel3D §2.2): an asset in the TRELLIS frame is rendered
//! from Hammersley views, each view becomes a per-pixel feature map through a [`FeatureBackbone`], and
//! every query point (voxel centres, vertices) gets the mean of its bilinear samples over the views that
//! see it, followed by a sinusoidal encoding of its position.
//!
//! Shapes: a [`FeatureMap`] is `[height, width, channels]` row-major over its view's image (any
//! resolution: a ViT's patch grid or the image itself). Lifted features are `[points, width]` row-major,
//! `width = backbone channels + 6 * frequencies` ([`Lifter::width`]), so models read the width from here
//! and never hard-code it.
//!
//! Choices (where TRELLIS averages over all views with no visibility test, the geometric default can
//! afford one):
//! - Sampling is bilinear with `align_corners = false` and zero padding, as TRELLIS's `grid_sample`.
//! - A view sees a point when the pixel the point projects into is covered by a surface at most
//!   `visibility_tolerance` in front of the point's own depth (a voxel centre lies up to half a voxel
//!   diagonal off the surface). A point no view sees takes the plain mean over all views. Near the
//!   silhouette the bilinear footprint still reaches background pixels, so coverage there is below 1.
//! - Views are processed in order and each point sums them in that order, so the result does not depend
//!   on the thread count.
//! - Position encoding: `sin(2^f pi p), cos(2^f pi p)` for `f < frequencies`, per axis.

use std::time::Instant;

use glam::{Vec2, Vec3, Vec4};
use rayon::prelude::*;

use crate::asset::Mesh;
use crate::render::{self, Camera, ImageSet, Images, RenderError, RenderMesh, RenderOptions, Renderer};

/// Points per parallel task of the sampling pass (fixed, so the split never depends on the thread count).
const POINT_CHUNK: usize = 512;

/// A per-pixel feature image of one view, `[height, width, channels]` row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

/// Turns one rendered view into a feature map: the pluggable image model of feature lifting.
pub trait FeatureBackbone: Sync {
    /// Channels per feature-map pixel.
    fn channels(&self) -> usize;
    /// The images this backbone reads (depth and mask are rendered for the visibility test anyway).
    fn images(&self) -> ImageSet;
    /// The feature map of one view.
    fn features(&self, view: &Images, camera: &Camera) -> FeatureMap;
}

/// The default backbone, computed from the renderer alone: per pixel the world normal (3), the view
/// depth relative to the camera's distance from the origin (1), coverage (1) and the unlit albedo (3);
/// background pixels are all zero.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GeometricBackbone;

/// Channels of [`GeometricBackbone`]'s feature maps.
pub const GEOMETRIC_CHANNELS: usize = 8;

impl FeatureBackbone for GeometricBackbone {
    fn channels(&self) -> usize {
        GEOMETRIC_CHANNELS
    }

    fn images(&self) -> ImageSet {
        ImageSet { color: true, normal: true, depth: true, mask: true, ..ImageSet::NONE }
    }

    fn features(&self, view: &Images, camera: &Camera) -> FeatureMap {
        let distance = camera.eye.length();
        let mut data = vec![0.0; view.mask.len() * GEOMETRIC_CHANNELS];
        for (p, out) in data.chunks_exact_mut(GEOMETRIC_CHANNELS).enumerate() {
            if view.mask[p] {
                let (n, c) = (view.normal[p], view.color[p]);
                out.copy_from_slice(&[n.x, n.y, n.z, view.depth[p] - distance, 1.0, c.x, c.y, c.z]);
            }
        }
        FeatureMap {
            width: view.width as usize,
            height: view.height as usize,
            channels: GEOMETRIC_CHANNELS,
            data,
        }
    }
}

/// How features are lifted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiftConfig {
    /// Hammersley views (TRELLIS renders 150; 12-24 suffice for the tiny models, rigel3d.md §14).
    pub views: u32,
    /// Square render size, pixels.
    pub image_size: u32,
    /// TRELLIS's per-object view offset in [0, 1)^2.
    pub view_offset: Vec2,
    /// Octaves of the position encoding.
    pub frequencies: usize,
    /// How far in front of a point the visible surface may lie and the point still count as seen.
    pub visibility_tolerance: f32,
}

impl Default for LiftConfig {
    fn default() -> Self {
        LiftConfig {
            views: 24,
            image_size: 256,
            view_offset: Vec2::ZERO,
            frequencies: 4,
            // Two voxels of the 64^3 grid: more than a voxel centre's half diagonal off the surface.
            visibility_tolerance: 2.0 / 64.0,
        }
    }
}

/// Wall time of the phases of one lift, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LiftTimings {
    pub prepare_ms: f64,
    pub render_ms: f64,
    pub backbone_ms: f64,
    pub sample_ms: f64,
}

/// Lifts a backbone's view features onto points.
pub struct Lifter<'b> {
    pub backbone: &'b dyn FeatureBackbone,
    pub config: LiftConfig,
}

impl Lifter<'_> {
    /// Feature width of every lifted point.
    pub fn width(&self) -> usize {
        self.backbone.channels() + 6 * self.config.frequencies
    }

    /// Features `[point_sets[s].len(), width]` for each point set, from one set of renders of `mesh`
    /// (in the TRELLIS frame), with the time each phase took.
    pub fn lift(
        &self,
        mesh: &Mesh,
        point_sets: &[&[Vec3]],
    ) -> Result<(Vec<Vec<f32>>, LiftTimings), RenderError> {
        let mut timings = LiftTimings::default();
        let start = Instant::now();
        let albedo = vertex_albedo(mesh);
        let prepared = RenderMesh {
            positions: &mesh.positions,
            triangles: &mesh.triangles,
            normals: (mesh.normals.len() == mesh.positions.len()).then_some(&mesh.normals[..]),
            colors: Some(&albedo),
        }
        .prepare()?;
        let cameras =
            render::hammersley_cameras(self.config.views, self.config.view_offset, self.config.image_size)?;
        let channels = self.backbone.channels();
        let mut images = self.backbone.images();
        images.depth = true;
        images.mask = true;
        let options = RenderOptions { images, shaded: false, ..RenderOptions::default() };
        let points: Vec<Vec3> = point_sets.iter().flat_map(|s| s.iter().copied()).collect();
        // Per point: the sum over seeing views, their count, and the sum over all views.
        let mut seen = vec![0.0f32; points.len() * channels];
        let mut every = vec![0.0f32; points.len() * channels];
        let mut seen_count = vec![0u32; points.len()];
        let mut renderer = Renderer::default();
        timings.prepare_ms = ms_since(start);
        for camera in &cameras {
            let t = Instant::now();
            let view = renderer.render(&prepared, camera, &options)?;
            timings.render_ms += ms_since(t);
            let t = Instant::now();
            let map = self.backbone.features(view, camera);
            timings.backbone_ms += ms_since(t);
            let t = Instant::now();
            let tolerance = self.config.visibility_tolerance;
            seen.par_chunks_mut(POINT_CHUNK * channels)
                .zip(every.par_chunks_mut(POINT_CHUNK * channels))
                .zip(seen_count.par_chunks_mut(POINT_CHUNK))
                .zip(points.par_chunks(POINT_CHUNK))
                .for_each(|(((seen, every), counts), points)| {
                    let mut sample = vec![0.0; channels];
                    for (k, &p) in points.iter().enumerate() {
                        let Some((pixel, depth)) = camera.project(p) else { continue };
                        bilinear(&map, pixel, view.width, view.height, &mut sample);
                        let out = k * channels..(k + 1) * channels;
                        add_into(&mut every[out.clone()], &sample);
                        if sees(view, pixel, depth, tolerance) {
                            add_into(&mut seen[out], &sample);
                            counts[k] += 1;
                        }
                    }
                });
            timings.sample_ms += ms_since(t);
        }
        let t = Instant::now();
        let width = self.width();
        let frequencies = self.config.frequencies;
        let views = cameras.len() as f32;
        let mut lifted = Vec::with_capacity(point_sets.len());
        let mut first = 0;
        for set in point_sets {
            let mut out = vec![0.0; set.len() * width];
            out.par_chunks_mut(POINT_CHUNK * width).enumerate().for_each(|(chunk, out)| {
                for (k, row) in out.chunks_exact_mut(width).enumerate() {
                    let i = first + chunk * POINT_CHUNK + k;
                    let (sum, n) = match seen_count[i] {
                        0 => (&every[i * channels..(i + 1) * channels], views),
                        n => (&seen[i * channels..(i + 1) * channels], n as f32),
                    };
                    for (o, s) in row[..channels].iter_mut().zip(sum) {
                        *o = s / n;
                    }
                    position_encoding(points[i], frequencies, &mut row[channels..]);
                }
            });
            first += set.len();
            lifted.push(out);
        }
        timings.sample_ms += ms_since(t);
        Ok((lifted, timings))
    }
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn add_into(acc: &mut [f32], values: &[f32]) {
    for (a, v) in acc.iter_mut().zip(values) {
        *a += v;
    }
}

/// Whether the view shows the point: the pixel it projects into is covered, by a surface no nearer than
/// `tolerance` in front of the point's own `depth`.
fn sees(view: &Images, pixel: Vec2, depth: f32, tolerance: f32) -> bool {
    let (x, y) = (pixel.x.floor(), pixel.y.floor());
    if x < 0.0 || y < 0.0 || x >= view.width as f32 || y >= view.height as f32 {
        return false;
    }
    let i = y as usize * view.width as usize + x as usize;
    view.mask[i] && depth <= view.depth[i] + tolerance
}

/// Bilinear sample of `map` at continuous image position `pixel` of a `width x height` image
/// (`align_corners = false`, zero padding), into `out`.
fn bilinear(map: &FeatureMap, pixel: Vec2, width: u32, height: u32, out: &mut [f32]) {
    out.fill(0.0);
    let u = pixel.x * map.width as f32 / width as f32 - 0.5;
    let v = pixel.y * map.height as f32 / height as f32 - 0.5;
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
            let (x, y) = (x0 as i64 + dx, y0 as i64 + dy);
            if x < 0 || y < 0 || x >= map.width as i64 || y >= map.height as i64 {
                continue;
            }
            let base = (y as usize * map.width + x as usize) * map.channels;
            add_scaled(out, &map.data[base..base + map.channels], wx * wy);
        }
    }
}

fn add_scaled(acc: &mut [f32], values: &[f32], scale: f32) {
    for (a, v) in acc.iter_mut().zip(values) {
        *a += scale * v;
    }
}

/// `sin(2^f pi p), cos(2^f pi p)` per axis for `f < frequencies`, into `out` (`6 * frequencies`).
pub fn position_encoding(p: Vec3, frequencies: usize, out: &mut [f32]) {
    for f in 0..frequencies {
        let scaled = p * (std::f32::consts::PI * (1u32 << f) as f32);
        for (axis, value) in scaled.to_array().into_iter().enumerate() {
            out[6 * f + 2 * axis] = value.sin();
            out[6 * f + 2 * axis + 1] = value.cos();
        }
    }
}

/// Per-vertex linear RGB albedo: the vertex colour times the base-colour texture (sRGB decoded) at the
/// vertex's UV, each when present; white when neither is.
pub fn vertex_albedo(mesh: &Mesh) -> Vec<Vec3> {
    let texture = (mesh.base_color_texture.as_ref())
        .filter(|t| t.width() > 0 && t.height() > 0 && mesh.uvs.len() == mesh.positions.len());
    (0..mesh.positions.len())
        .map(|v| {
            let color = mesh.colors.get(v).copied().unwrap_or(Vec4::ONE).truncate();
            let texel = texture.map_or(Vec3::ONE, |t| sample_texture(t, mesh.uvs[v]));
            (color * texel).clamp(Vec3::ZERO, Vec3::ONE)
        })
        .collect()
}

/// Nearest texel at `uv` (glTF: origin top-left, repeat wrapping), sRGB decoded to linear.
fn sample_texture(texture: &image::RgbaImage, uv: Vec2) -> Vec3 {
    let (w, h) = (texture.width(), texture.height());
    let wrap = |t: f32, n: u32| ((t.rem_euclid(1.0) * n as f32) as u32).min(n - 1);
    let texel = texture.get_pixel(wrap(uv.x, w), wrap(uv.y, h));
    let decode = |c: u8| {
        let c = c as f32 / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    Vec3::new(decode(texel[0]), decode(texel[1]), decode(texel[2]))
}

#[cfg(test)]
mod tests;
