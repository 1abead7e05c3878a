//! Rig previews: front and side views side by side, faces coloured by blended skin-weight colours
//! (one distinct colour per joint), skeleton drawn on top as bones (lines) and joints (dots), joint
//! names optional (a built-in 5x7 bitmap font, upper case), laid out by [`place_labels`] so no two overlap.
//!
//! The asset is shown in the TRELLIS frame (a normalised copy): the front view looks from +Z
//! (characters face +Z), the side view from +X (the character's left), both with +Y up.

use super::{Camera, ImageSet, RenderError, RenderMesh, RenderOptions, Renderer};
use crate::asset::{RiggedAsset, Skin};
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

/// Pixel size of `text` in the 5x7 font at `scale` (one pixel of spacing after each glyph, kept as margin).
pub fn text_extent(text: &str, scale: u32) -> Vec2 {
    Vec2::new((text.chars().count() * 6 * scale as usize) as f32, (8 * scale) as f32)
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

/// Fills every pixel whose centre lies within `radius` of the segment a-b (a disc when a == b).
pub fn draw_segment(image: &mut RgbaImage, a: Vec2, b: Vec2, radius: f32, color: Rgba<u8>) {
    let (lo, hi) = (a.min(b) - radius, a.max(b) + radius);
    let (w, h) = (image.width() as f32, image.height() as f32);
    if !(lo.is_finite() && hi.is_finite()) || hi.x < 0.0 || hi.y < 0.0 || lo.x > w || lo.y > h {
        return;
    }
    let ab = b - a;
    let len_sq = ab.length_squared();
    for y in lo.y.max(0.0) as u32..(hi.y.min(h - 1.0) as u32 + 1).min(image.height()) {
        for x in lo.x.max(0.0) as u32..(hi.x.min(w - 1.0) as u32 + 1).min(image.width()) {
            let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            let t = if len_sq > 0.0 { ((p - a).dot(ab) / len_sq).clamp(0.0, 1.0) } else { 0.0 };
            if (a + t * ab - p).length_squared() <= radius * radius {
                image.put_pixel(x, y, color);
            }
        }
    }
}

/// Draws `text` with its top-left corner at `at`, each font pixel `scale` x `scale` image pixels.
pub fn draw_text(image: &mut RgbaImage, at: Vec2, text: &str, scale: u32, color: Rgba<u8>) {
    for (k, ch) in text.chars().enumerate() {
        let rows = glyph(ch);
        for (row, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits >> (4 - col) & 1 == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let x = at.x + ((k as u32 * 6 + col) * scale + dx) as f32;
                        let y = at.y + (row as u32 * scale + dy) as f32;
                        if x >= 0.0 && y >= 0.0 && (x as u32) < image.width() && (y as u32) < image.height() {
                            image.put_pixel(x as u32, y as u32, color);
                        }
                    }
                }
            }
        }
    }
}

/// 5x7 glyph rows (bit 4 = leftmost column); letters in upper case, unknown characters as '?'.
fn glyph(ch: char) -> [u8; 7] {
    match ch.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        ' ' => [0x00; 7],
        _ => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_disjoint_and_inside(boxes: &[Option<LabelBox>], bounds: Vec2) {
        let placed: Vec<&LabelBox> = boxes.iter().flatten().collect();
        for (i, a) in placed.iter().enumerate() {
            assert!(a.min.cmpge(Vec2::ZERO).all() && (a.min + a.extent).cmple(bounds).all(), "{a:?} outside");
            for b in &placed[i + 1..] {
                assert!(!a.overlaps(b), "{a:?} overlaps {b:?}");
            }
        }
    }

    #[test]
    fn left_and_right_names_of_a_symmetric_pair_go_to_their_own_sides() {
        // The R_EAR / L_EAR case: two joints a few pixels either side of the centre line.
        let anchors = [Some(Vec2::new(254.0, 100.0)), Some(Vec2::new(258.0, 100.0))];
        let boxes = place_labels(&anchors, &["R_EAR", "L_EAR"], 1, 256.0, Vec2::splat(512.0));
        let (right_ear, left_ear) = (boxes[0].unwrap(), boxes[1].unwrap());
        assert!(right_ear.min.x + right_ear.extent.x <= 254.0, "{right_ear:?} not left of its joint");
        assert!(left_ear.min.x >= 258.0, "{left_ear:?} not right of its joint");
        assert!(!right_ear.leader && !left_ear.leader);
        assert_disjoint_and_inside(&boxes, Vec2::splat(512.0));
    }

    #[test]
    fn names_of_joints_at_one_point_stack_without_overlap() {
        // A hand: 15 finger joints within a few pixels of each other, near the right border.
        let anchors: Vec<Option<Vec2>> =
            (0..15).map(|k| Some(Vec2::new(480.0 + (k % 3) as f32, 300.0 + (k / 3) as f32))).collect();
        let names: Vec<String> = (0..15).map(|k| format!("FINGER_{k}")).collect();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let bounds = Vec2::splat(512.0);
        let boxes = place_labels(&anchors, &names, 1, 256.0, bounds);
        assert!(boxes.iter().all(Option::is_some), "room for all: {boxes:?}");
        assert_disjoint_and_inside(&boxes, bounds);
        assert!(boxes.iter().flatten().filter(|b| b.leader).count() >= 13);
    }

    #[test]
    fn a_name_without_room_is_left_out_rather_than_overlapping() {
        let anchors = vec![Some(Vec2::new(20.0, 8.0)); 40];
        let bounds = Vec2::new(64.0, 16.0);
        let boxes = place_labels(&anchors, &["JOINT"; 40], 1, 32.0, bounds);
        assert!(boxes.iter().any(Option::is_none) && boxes.iter().any(Option::is_some));
        assert_disjoint_and_inside(&boxes, bounds);
    }
}
