//! Rig previews: front and side views side by side, faces coloured by blended skin-weight colours
//! (one distinct colour per joint), skeleton drawn on top as bones (lines) and joints (dots), joint
//! names optional (the 5x7 bitmap font of [`crate::draw`]), laid out by [`place_labels`] so no two overlap.
//!
//! The asset is shown in the TRELLIS frame (a normalised copy): the front view looks from +Z
//! (characters face +Z), the side view from +X (the character's left), both with +Y up.

use super::{Camera, ImageSet, RenderError, RenderMesh, RenderOptions, Renderer};
use crate::asset::{RiggedAsset, Skin};
use crate::draw::{draw_segment, draw_text, text_extent};
use glam::{Vec2, Vec3};
use image::{Rgba, RgbaImage};

const BACKGROUND: Vec3 = Vec3::new(0.16, 0.17, 0.19);
/// Unweighted vertices and unrigged meshes.
const NEUTRAL: Vec3 = Vec3::splat(0.75);
const BONE: Rgba<u8> = Rgba([245, 245, 245, 255]);
const OUTLINE: Rgba<u8> = Rgba([20, 20, 20, 255]);
/// Lines from a joint to its name when the name had to move off the joint's line.
const LEADER: Rgba<u8> = Rgba([170, 170, 170, 255]);
/// Camera distance and field of view of the two preview views (the unit cube fills ~80% of the height).
const VIEW_DISTANCE: f32 = 1.9;
const VIEW_FOV_DEGREES: f32 = 36.0;

/// A distinct, saturated colour for each joint (golden-ratio hue steps).
pub fn joint_colors(count: usize) -> Vec<Vec3> {
    (0..count)
        .map(|j| {
            let hue = (j as f32 * 0.618_034).fract() * 6.0;
            let (s, v) = (0.7, 0.95);
            let c = v * s;
            let x = c * (1.0 - (hue % 2.0 - 1.0).abs());
            let rgb = match hue as u32 {
                0 => Vec3::new(c, x, 0.0),
                1 => Vec3::new(x, c, 0.0),
                2 => Vec3::new(0.0, c, x),
                3 => Vec3::new(0.0, x, c),
                4 => Vec3::new(x, 0.0, c),
                _ => Vec3::new(c, 0.0, x),
            };
            rgb + (v - c)
        })
        .collect()
}

/// Per-vertex colour: the skin weights blending the joints' colours (neutral where no joint is known).
pub fn skin_colors(skin: &Skin, colors: &[Vec3], vertices: usize) -> Vec<Vec3> {
    (0..vertices)
        .map(|v| {
            let influences = skin.influences.get(v).map_or(&[][..], |i| &i[..]);
            let (mut sum, mut total) = (Vec3::ZERO, 0.0);
            for inf in influences {
                if let Some(c) = colors.get(inf.joint as usize) {
                    sum += inf.weight.max(0.0) * *c;
                    total += inf.weight.max(0.0);
                }
            }
            if total > 0.0 {
                sum / total
            } else {
                NEUTRAL
            }
        })
        .collect()
}

/// The preview image: two `size` x `size` views side by side.
///
/// ```
/// let rig = rigel::asset::load("tests/data/clip.gltf")?;
/// let image = rigel::render::preview::preview_image(&rig, 64, true)?;
/// assert_eq!(image.dimensions(), (128, 64));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn preview_image(asset: &RiggedAsset, size: u32, names: bool) -> Result<RgbaImage, RenderError> {
    let mut normalized = asset.clone();
    normalized.normalize();
    let joints = normalized.skeleton.as_ref().map_or(0, |s| s.joints.len());
    let palette = joint_colors(joints);
    let colors = match &normalized.skin {
        Some(skin) => skin_colors(skin, &palette, normalized.mesh.positions.len()),
        None => vec![NEUTRAL; normalized.mesh.positions.len()],
    };
    let mesh = RenderMesh {
        positions: &normalized.mesh.positions,
        triangles: &normalized.mesh.triangles,
        normals: None,
        colors: Some(&colors),
    }
    .prepare()?;
    // The colour image alone; without a mask its alpha is opaque everywhere.
    let options = RenderOptions {
        images: ImageSet { color: true, ..ImageSet::NONE },
        background: BACKGROUND,
        light_direction: None,
        ambient: 0.35,
        ..RenderOptions::default()
    };
    let mut out = RgbaImage::new(2 * size, size);
    let mut renderer = Renderer::default();
    for (view, eye) in [Vec3::Z, Vec3::X].into_iter().enumerate() {
        let camera = Camera::look_at(eye * VIEW_DISTANCE, Vec3::ZERO, Vec3::Y, VIEW_FOV_DEGREES, size, size)?;
        let mut tile =
            renderer.render(&mesh, &camera, &options)?.color_rgba8().expect("colour was requested");
        if let Some(skeleton) = &normalized.skeleton {
            let scale = (size as f32 / 512.0).max(0.5);
            let heads: Vec<Option<Vec2>> =
                skeleton.joints.iter().map(|j| camera.project(j.rest_position).map(|(xy, _)| xy)).collect();
            for (j, joint) in skeleton.joints.iter().enumerate() {
                let parent = joint.parent.and_then(|p| heads.get(p).copied().flatten());
                if let (Some(a), Some(b)) = (parent, heads[j]) {
                    draw_segment(&mut tile, a, b, 2.6 * scale, OUTLINE);
                    draw_segment(&mut tile, a, b, 1.4 * scale, BONE);
                }
            }
            for (j, head) in heads.iter().enumerate() {
                let Some(head) = *head else { continue };
                let c = (palette[j] * 255.0).round();
                draw_segment(&mut tile, head, head, 4.5 * scale, OUTLINE);
                draw_segment(
                    &mut tile,
                    head,
                    head,
                    3.2 * scale,
                    Rgba([c.x as u8, c.y as u8, c.z as u8, 255]),
                );
            }
            if names {
                let glyph_scale = (scale.round() as u32).max(1);
                let names: Vec<&str> = skeleton.joints.iter().map(|j| j.name.as_str()).collect();
                let bounds = Vec2::splat(size as f32);
                let labels = place_labels(&heads, &names, glyph_scale, size as f32 / 2.0, bounds);
                // Every leader line before any name, so no line crosses a name drawn earlier.
                for (head, label) in heads.iter().zip(&labels) {
                    if let (Some(head), Some(label)) = (head, label.filter(|l| l.leader)) {
                        draw_segment(&mut tile, *head, label.nearest_point(*head), 0.6 * scale, LEADER);
                    }
                }
                for (name, label) in names.iter().zip(&labels) {
                    let Some(label) = label else { continue };
                    draw_text(&mut tile, label.min + Vec2::ONE, name, glyph_scale, OUTLINE);
                    draw_text(&mut tile, label.min, name, glyph_scale, BONE);
                }
            }
        }
        image::imageops::replace(&mut out, &tile, (view as u32 * size) as i64, 0);
    }
    Ok(out)
}

/// A joint name's box in a preview view: top-left corner `min`, size `extent` (pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LabelBox {
    pub min: Vec2,
    pub extent: Vec2,
    /// Placed away from its joint, so a thin line connects the two.
    pub leader: bool,
}

impl LabelBox {
    fn overlaps(&self, other: &LabelBox) -> bool {
        let (a_max, b_max) = (self.min + self.extent, other.min + other.extent);
        self.min.x < b_max.x && other.min.x < a_max.x && self.min.y < b_max.y && other.min.y < a_max.y
    }

    /// The point of the box closest to `p`.
    pub fn nearest_point(&self, p: Vec2) -> Vec2 {
        p.clamp(self.min, self.min + self.extent)
    }
}

/// [`preview_image`] encoded as a PNG file's bytes.
pub fn preview_png(asset: &RiggedAsset, size: u32, names: bool) -> Result<Vec<u8>, RenderError> {
    let mut png = Vec::new();
    image::DynamicImage::ImageRgba8(preview_image(asset, size, names)?)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| RenderError::Encode(e.to_string()))?;
    Ok(png)
}

/// Greedy label layout: each joint's name (in joint order) takes the first free spot, nearest first,
/// beside its joint on the outer side of the view (right of `center_x` labels go right, left of it go
/// left, so a left/right pair never shares a side), then on the inner side, sliding up and down by whole
/// lines. A box never overlaps an earlier one or leaves `bounds`; a name with no free spot is left out
/// (`None`, as for joints not in view). Boxes moved off their joint's line get a leader line.
pub fn place_labels(
    anchors: &[Option<Vec2>],
    names: &[&str],
    scale: u32,
    center_x: f32,
    bounds: Vec2,
) -> Vec<Option<LabelBox>> {
    /// Lines a label may slide up or down from its joint.
    const MAX_LINE_SHIFT: i32 = 12;
    let gap = 4.0 * scale as f32;
    let mut placed: Vec<LabelBox> = Vec::new();
    anchors
        .iter()
        .zip(names)
        .map(|(anchor, name)| {
            let anchor = (*anchor)?;
            let extent = text_extent(name, scale);
            let right = anchor.x + gap;
            let left = anchor.x - gap - extent.x;
            let sides = if anchor.x >= center_x { [right, left] } else { [left, right] };
            // Line shifts in the order 0, -1, 1, -2, 2, ...
            let line_shift = |i: i32| if i % 2 == 1 { -(i + 1) / 2 } else { i / 2 };
            let chosen = sides
                .into_iter()
                .flat_map(|x| (0..=2 * MAX_LINE_SHIFT).map(move |i| (x, line_shift(i))))
                .map(|(x, line)| LabelBox {
                    min: Vec2::new(x, anchor.y - extent.y / 2.0 + line as f32 * extent.y),
                    extent,
                    leader: line != 0,
                })
                .find(|b| {
                    b.min.cmpge(Vec2::ZERO).all()
                        && (b.min + b.extent).cmple(bounds).all()
                        && placed.iter().all(|p| !p.overlaps(b))
                })?;
            placed.push(chosen);
            Some(chosen)
        })
        .collect()
}
