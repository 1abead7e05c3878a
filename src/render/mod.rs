//! Software rasteriser: cameras in, images out (colour, normal, depth, mask, triangle id, barycentrics).
//!
//! Frame: Rigel's +Y-up right-handed frame. Cameras follow OpenGL: they look down their -Z axis with
//! +Y up; `world_to_camera` is the view matrix and `camera_to_world` its inverse (TRELLIS's
//! `transform_matrix`). `fov` is the full field of view across the image's larger side (TRELLIS's
//! `camera_angle_x` for its square renders). Pixel (x, y) has its centre at (x + 0.5, y + 0.5), row 0
//! at the top; images are row-major, `width * height` entries.
//!
//! Pipeline: vertices to camera space; triangles clipped against the near plane and projected
//! (parallel over fixed chunks of triangles); binned into bands of `BAND_ROWS` rows; each band
//! rasterised independently (rayon), using the band's slices of the depth, triangle and barycentric
//! images as its z-buffer (view depth, perspective-correct barycentrics), then its visible pixels
//! shaded (deferred, so each pixel is shaded once) and the rest set to background, so every output
//! pixel is written once while its band is in cache. A triangle's edge functions and pixel bounds are
//! set up once, not once per band it touches. Both faces are drawn. Ties keep the lower triangle
//! index (a band processes its triangles in index order and replaces only on strictly nearer depth),
//! so images are identical for any thread count.

pub mod camera;
pub mod preview;

pub use camera::{hammersley_cameras, Camera};

use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// Rows per band of the parallel rasteriser (fixed, so the split never depends on the thread count;
/// small enough that a band's z-buffer stays in cache and below the allocator's mmap threshold).
const BAND_ROWS: usize = 8;
/// Triangles per setup work item.
const SETUP_CHUNK: usize = 4096;

/// Errors from rendering user data.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RenderError {
    #[error("image size {width}x{height} is invalid (1 to {max} pixels per side)")]
    BadSize { width: u32, height: u32, max: u32 },
    #[error("camera is invalid: {0}")]
    BadCamera(&'static str),
    #[error("{attribute} has {got} entries but the mesh has {vertices} vertices")]
    AttributeSize { attribute: &'static str, got: usize, vertices: usize },
    #[error(transparent)]
    Geometry(#[from] crate::geometry::GeometryError),
}

/// A mesh as the renderer sees it. Optional per-vertex attributes must match `positions` in length.
#[derive(Clone, Copy, Debug)]
pub struct RenderMesh<'a> {
    pub positions: &'a [Vec3],
    pub triangles: &'a [[u32; 3]],
    /// Shading normals; face normals are used when absent.
    pub normals: Option<&'a [Vec3]>,
    /// Base colours (RGB in [0, 1]); `RenderOptions::base_color` when absent.
    pub colors: Option<&'a [Vec3]>,
}

/// How the colour image is shaded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    pub base_color: Vec3,
    pub background: Vec3,
    /// Direction towards the light, in world space; `None` lights from the camera (headlight).
    pub light_direction: Option<Vec3>,
    /// Fraction of the base colour shown on surfaces facing away from the light.
    pub ambient: f32,
    /// When false the colour image is the unlit base colour.
    pub shaded: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            base_color: Vec3::splat(0.8),
            background: Vec3::ZERO,
            light_direction: None,
            ambient: 0.3,
            shaded: true,
        }
    }
}

/// Background marker in `Images::triangle`.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// One rendered view. Background pixels: colour = background, normal 0, depth +inf, mask false,
/// triangle `NO_TRIANGLE`, barycentric 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Images {
    pub width: u32,
    pub height: u32,
    pub color: Vec<Vec3>,
    /// World-space unit normals of the visible surface (as given, not flipped towards the camera).
    pub normal: Vec<Vec3>,
    /// View depth: distance along the camera's viewing axis.
    pub depth: Vec<f32>,
    pub mask: Vec<bool>,
    /// Index of the visible triangle.
    pub triangle: Vec<u32>,
    /// Perspective-correct weights of the visible triangle's three vertices.
    pub barycentric: Vec<Vec3>,
}

/// A projected (possibly clipped) triangle ready for scan conversion.
#[derive(Clone, Copy, Debug)]
struct ScreenTriangle {
    /// Edge functions scaled to barycentrics: corner i's screen weight at pixel centre p is
    /// `edges[i].0 . p + edges[i].1`.
    edges: [(Vec2, f32); 3],
    /// 1 / view depth at each corner.
    inv_depth: Vec3,
    /// Each corner's barycentrics in the original triangle (differ from the identity after clipping).
    source_bary: [Vec3; 3],
    triangle: u32,
    /// Inclusive pixel bounds of the pixel centres it may cover, inside the image.
    x_first: u32,
    x_last: u32,
    y_first: u32,
    y_last: u32,
}

/// Renders one view of `mesh`.
pub fn render(mesh: &RenderMesh, camera: &Camera, options: &RenderOptions) -> Result<Images, RenderError> {
    let mut images = Images::empty();
    render_into(mesh, camera, options, &mut images)?;
    Ok(images)
}

/// Renders one view into `images`, reusing its buffers (resized to the camera's image): the form to use
/// when rendering many views, since it spares the allocation and page faults of fresh images.
pub fn render_into(
    mesh: &RenderMesh,
    camera: &Camera,
    options: &RenderOptions,
    images: &mut Images,
) -> Result<(), RenderError> {
    crate::geometry::validate_mesh(mesh.positions, mesh.triangles)?;
    let vertices = mesh.positions.len();
    for (attribute, len) in
        [("normals", mesh.normals.map(<[_]>::len)), ("colors", mesh.colors.map(<[_]>::len))]
    {
        if let Some(got) = len.filter(|&n| n != vertices) {
            return Err(RenderError::AttributeSize { attribute, got, vertices });
        }
    }
    let (width, height) = (camera.width as usize, camera.height as usize);
    let camera_space: Vec<Vec3> =
        mesh.positions.par_iter().map(|&p| camera.world_to_camera.transform_point3(p)).collect();
    // Per-chunk lists, binned by reference in chunk order (triangle order) rather than concatenated.
    let screen: Vec<Vec<ScreenTriangle>> = mesh
        .triangles
        .par_chunks(SETUP_CHUNK)
        .enumerate()
        .map(|(chunk, tris)| {
            let mut out = Vec::with_capacity(tris.len());
            for (k, tri) in tris.iter().enumerate() {
                setup_triangle(camera, &camera_space, *tri, (chunk * SETUP_CHUNK + k) as u32, &mut out);
            }
            out
        })
        .collect();
    let bands = height.div_ceil(BAND_ROWS);
    let mut bins: Vec<Vec<&ScreenTriangle>> = vec![Vec::new(); bands];
    for t in screen.iter().flatten() {
        for bin in &mut bins[t.y_first as usize / BAND_ROWS..=t.y_last as usize / BAND_ROWS] {
            bin.push(t);
        }
    }
    images.resize(camera.width, camera.height);
    let chunk = BAND_ROWS * width;
    (
        images.color.par_chunks_mut(chunk),
        images.normal.par_chunks_mut(chunk),
        images.depth.par_chunks_mut(chunk),
        images.mask.par_chunks_mut(chunk),
        images.triangle.par_chunks_mut(chunk),
        images.barycentric.par_chunks_mut(chunk),
        bins.par_iter(),
    )
        .into_par_iter()
        .enumerate()
        .for_each(|(band, (color, normal, depth, mask, triangle, barycentric, bin))| {
            // Rasterise the band into its depth/triangle/barycentric slices, then shade the covered
            // pixels and clear the rest to background.
            depth.fill(f32::INFINITY);
            triangle.fill(NO_TRIANGLE);
            let mut zbuffer = ZBuffer { depth, triangle, barycentric };
            for t in bin {
                rasterize(t, &mut zbuffer, width, band * BAND_ROWS);
            }
            for k in 0..color.len() {
                if zbuffer.triangle[k] == NO_TRIANGLE {
                    (color[k], normal[k], mask[k], zbuffer.barycentric[k]) =
                        (options.background, Vec3::ZERO, false, Vec3::ZERO);
                } else {
                    (color[k], normal[k]) =
                        shade(mesh, camera.eye, options, zbuffer.triangle[k], zbuffer.barycentric[k]);
                    mask[k] = true;
                }
            }
        });
    Ok(())
}

/// Clips a triangle to the near plane, projects it and appends the (0, 1 or 2) screen triangles.
fn setup_triangle(
    camera: &Camera,
    camera_space: &[Vec3],
    tri: [u32; 3],
    id: u32,
    out: &mut Vec<ScreenTriangle>,
) {
    let near = camera.near;
    let corners = tri.map(|i| camera_space[i as usize]);
    let in_front = corners.map(|c| -c.z >= near);
    if !in_front.iter().any(|&f| f) {
        return;
    }
    // Sutherland-Hodgman against -z >= near, carrying barycentrics of the source triangle.
    // At most 4 corners survive clipping a triangle against one plane.
    let mut polygon = [(Vec3::ZERO, Vec3::ZERO); 4];
    let mut corners_kept = 0;
    for k in 0..3 {
        let (a, b) = (k, (k + 1) % 3);
        if in_front[a] {
            polygon[corners_kept] = (corners[a], Vec3::AXES[a]);
            corners_kept += 1;
        }
        if in_front[a] != in_front[b] {
            let t = (-near - corners[a].z) / (corners[b].z - corners[a].z);
            polygon[corners_kept] = (corners[a].lerp(corners[b], t), Vec3::AXES[a].lerp(Vec3::AXES[b], t));
            corners_kept += 1;
        }
    }
    let project = |c: Vec3| {
        let depth = -c.z;
        Vec2::new(
            0.5 * camera.width as f32 + camera.focal * c.x / depth,
            0.5 * camera.height as f32 - camera.focal * c.y / depth,
        )
    };
    for k in 1..corners_kept - 1 {
        let v = [polygon[0], polygon[k], polygon[k + 1]];
        let xy = v.map(|(c, _)| project(c));
        let (lo, hi) = (xy[0].min(xy[1]).min(xy[2]), xy[0].max(xy[1]).max(xy[2]));
        // Off-screen or covering no pixel centre: nothing to draw.
        if hi.x < 0.5 || hi.y < 0.5 || lo.x > camera.width as f32 - 0.5 || lo.y > camera.height as f32 - 0.5 {
            continue;
        }
        // Pixel centres inside the bounding box: first = ceil(lo - 0.5), last = floor(hi - 0.5).
        let (first, last) = ((lo - 0.5).ceil(), (hi - 0.5).floor());
        if first.x > last.x || first.y > last.y {
            continue;
        }
        if !(xy.iter().all(|p| p.is_finite())) {
            continue;
        }
        let [a, b, c] = xy;
        let area = (b - a).perp_dot(c - a);
        if area == 0.0 || !area.is_finite() {
            continue;
        }
        let inv_area = 1.0 / area;
        // w_i(p) = ((p - q) x (r - q)) / area for the edge q -> r opposite corner i.
        let edge = |q: Vec2, r: Vec2| {
            let d = (r - q) * inv_area;
            (Vec2::new(-d.y, d.x), d.y * q.x - d.x * q.y)
        };
        // The checks above guarantee first <= last on both axes once clamped to the image.
        out.push(ScreenTriangle {
            edges: [edge(b, c), edge(c, a), edge(a, b)],
            inv_depth: Vec3::from_array(v.map(|(c, _)| 1.0 / -c.z)),
            source_bary: v.map(|(_, b)| b),
            triangle: id,
            x_first: first.x.max(0.0) as u32,
            x_last: last.x.min(camera.width as f32 - 1.0) as u32,
            y_first: first.y.max(0.0) as u32,
            y_last: last.y.min(camera.height as f32 - 1.0) as u32,
        });
    }
}

/// A band's slices of the depth, triangle and barycentric images, used as its z-buffer.
struct ZBuffer<'a> {
    depth: &'a mut [f32],
    triangle: &'a mut [u32],
    barycentric: &'a mut [Vec3],
}

/// Scan-converts one triangle into a band of rows starting at image row `y0`.
fn rasterize(t: &ScreenTriangle, zbuffer: &mut ZBuffer, width: usize, y0: usize) {
    let band_rows = zbuffer.depth.len() / width;
    let y_first = (t.y_first as usize).max(y0);
    let y_last = (t.y_last as usize).min(y0 + band_rows - 1);
    let (x_first, x_last) = (t.x_first as usize, t.x_last as usize);
    let edges = &t.edges;
    // Along a row each rounded edge function is monotone in x (a product by a fixed factor plus fixed
    // terms), so the covered pixels form one run: once a pixel after the run fails, the row is done.
    // Only without NaN, hence the finiteness guard.
    let single_run = edges.iter().all(|(normal, offset)| normal.is_finite() && offset.is_finite());
    for y in y_first..=y_last {
        let py = y as f32 + 0.5;
        let row = (y - y0) * width;
        let mut in_run = false;
        for x in x_first..=x_last {
            let p = Vec2::new(x as f32 + 0.5, py);
            let w = Vec3::new(
                edges[0].0.dot(p) + edges[0].1,
                edges[1].0.dot(p) + edges[1].1,
                edges[2].0.dot(p) + edges[2].1,
            );
            if w.min_element() < 0.0 {
                if in_run && single_run {
                    break;
                }
                continue;
            }
            in_run = true;
            let weighted = w * t.inv_depth;
            let inv_depth = weighted.element_sum();
            let depth = 1.0 / inv_depth;
            let k = row + x;
            if depth < zbuffer.depth[k] {
                let persp = weighted * depth;
                zbuffer.depth[k] = depth;
                zbuffer.triangle[k] = t.triangle;
                zbuffer.barycentric[k] =
                    persp.x * t.source_bary[0] + persp.y * t.source_bary[1] + persp.z * t.source_bary[2];
            }
        }
    }
}

/// Colour and world normal of one visible fragment.
fn shade(mesh: &RenderMesh, eye: Vec3, options: &RenderOptions, triangle: u32, bary: Vec3) -> (Vec3, Vec3) {
    let tri = mesh.triangles[triangle as usize];
    let [p0, p1, p2] = tri.map(|i| mesh.positions[i as usize]);
    let face = || (p1 - p0).cross(p2 - p0).normalize_or_zero();
    let blend = |values: &[Vec3]| {
        bary.x * values[tri[0] as usize] + bary.y * values[tri[1] as usize] + bary.z * values[tri[2] as usize]
    };
    let normal = mesh.normals.map(blend).and_then(Vec3::try_normalize).unwrap_or_else(face);
    let base = mesh.colors.map_or(options.base_color, blend);
    let color = if options.shaded {
        let point = bary.x * p0 + bary.y * p1 + bary.z * p2;
        let light = options.light_direction.unwrap_or(eye - point).normalize_or_zero();
        base * (options.ambient + (1.0 - options.ambient) * normal.dot(light).abs())
    } else {
        base
    };
    // `max`/`min` also turn a NaN from user colours into 0.
    (color.max(Vec3::ZERO).min(Vec3::ONE), normal)
}

impl Images {
    /// Zero-sized images, to be filled by `render_into`.
    pub fn empty() -> Images {
        Images {
            width: 0,
            height: 0,
            color: Vec::new(),
            normal: Vec::new(),
            depth: Vec::new(),
            mask: Vec::new(),
            triangle: Vec::new(),
            barycentric: Vec::new(),
        }
    }

    /// Resizes to `width` x `height`, keeping stale pixels: the rasteriser writes every pixel.
    fn resize(&mut self, width: u32, height: u32) {
        let count = width as usize * height as usize;
        (self.width, self.height) = (width, height);
        self.color.resize(count, Vec3::ZERO);
        self.normal.resize(count, Vec3::ZERO);
        self.depth.resize(count, f32::INFINITY);
        self.mask.resize(count, false);
        self.triangle.resize(count, NO_TRIANGLE);
        self.barycentric.resize(count, Vec3::ZERO);
    }

    /// The colour image as 8-bit RGBA (alpha 255 on the surface, 0 elsewhere).
    pub fn color_rgba8(&self) -> image::RgbaImage {
        image::RgbaImage::from_fn(self.width, self.height, |x, y| {
            let i = (y * self.width + x) as usize;
            let c = (self.color[i] * 255.0).round();
            image::Rgba([c.x as u8, c.y as u8, c.z as u8, if self.mask[i] { 255 } else { 0 }])
        })
    }

    /// Number of covered pixels.
    pub fn coverage(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }
}
