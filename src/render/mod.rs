//! Software rasteriser: cameras in, images out (colour, normal, depth, mask, triangle id, barycentrics),
//! each image optional (`RenderOptions::images`).
//!
//! Frame: Rigel's +Y-up right-handed frame. Cameras follow OpenGL: they look down their -Z axis with
//! +Y up; `world_to_camera` is the view matrix and `camera_to_world` its inverse (TRELLIS's
//! `transform_matrix`). `fov` is the full field of view across the image's larger side (TRELLIS's
//! `camera_angle_x` for its square renders). Pixel (x, y) has its centre at (x + 0.5, y + 0.5), row 0
//! at the top; images are row-major, `width * height` entries.
//!
//! Pipeline: vertices to camera space and projected, once per vertex; triangles set up (clipped against
//! the near plane only when they cross it) and binned into bands of `BAND_ROWS` rows, in parallel over
//! fixed chunks of triangles, each chunk keeping its own bins; each band rasterised independently
//! (rayon) into a band-sized z-buffer (view depth, triangle, perspective-correct barycentrics), visiting
//! the chunks in order, then resolved: visible pixels shaded once (deferred), the rest set to
//! background, and only the requested images written, while the band is in cache. Both faces are
//! drawn. Ties keep the lower triangle index (a band sees its triangles in index order and replaces
//! only on strictly nearer depth), so images are identical for any thread count. A `Renderer` keeps
//! the images, projected vertices, screen triangles and bins across views; only the small per-worker band
//! z-buffers and the list of band slices are allocated per view.

pub mod camera;
pub mod preview;

pub use camera::{hammersley_cameras, Camera};

use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// Rows per band of the parallel rasteriser (fixed, so the split never depends on the thread count;
/// small enough that a band's z-buffer stays in cache, tall enough that few small triangles straddle two).
const BAND_ROWS: usize = 16;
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

/// Which images a render fills; the others are left empty (length 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageSet {
    pub color: bool,
    pub normal: bool,
    pub depth: bool,
    pub mask: bool,
    pub triangle: bool,
    pub barycentric: bool,
}

impl ImageSet {
    pub const ALL: ImageSet =
        ImageSet { color: true, normal: true, depth: true, mask: true, triangle: true, barycentric: true };
    pub const NONE: ImageSet = ImageSet {
        color: false,
        normal: false,
        depth: false,
        mask: false,
        triangle: false,
        barycentric: false,
    };
}

/// Which images a view produces and how its colour image is shaded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    pub images: ImageSet,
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
            images: ImageSet::ALL,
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
/// triangle `NO_TRIANGLE`, barycentric 0. Images not requested in `RenderOptions::images` are empty.
#[derive(Clone, Debug, Default, PartialEq)]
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

/// A vertex in screen space.
#[derive(Clone, Copy, Debug, Default)]
struct ProjectedVertex {
    /// Pixel position; meaningful only in front of the near plane.
    xy: Vec2,
    inv_depth: f32,
    /// View depth (-z in camera space).
    depth: f32,
}

/// A projected (possibly clipped) triangle ready for scan conversion (64 bytes, one cache line).
#[derive(Clone, Copy, Debug)]
struct ScreenTriangle {
    /// Edge functions scaled to barycentrics: corner i's screen weight at pixel centre p is
    /// `edges[i].0 . p + edges[i].1`.
    edges: [(Vec2, f32); 3],
    /// 1 / view depth at each corner.
    inv_depth: Vec3,
    triangle: u32,
    /// Index into its chunk's `clipped_corners` when clipped, `NOT_CLIPPED` otherwise.
    clipped: u32,
    /// Inclusive pixel bounds of the pixel centres it may cover, inside the image.
    x_first: u16,
    x_last: u16,
    y_first: u16,
    y_last: u16,
}

/// `ScreenTriangle::clipped` of a triangle drawn whole (its corners are the source triangle's).
const NOT_CLIPPED: u32 = u32::MAX;

/// The screen triangles set up from one chunk of `SETUP_CHUNK` source triangles.
#[derive(Clone, Debug, Default)]
struct SetupChunk {
    triangles: Vec<ScreenTriangle>,
    /// Each clipped screen triangle's corners as barycentrics of its source triangle.
    clipped_corners: Vec<[Vec3; 3]>,
    /// Per band, the indices into `triangles` of those touching it, in triangle order.
    bins: Vec<Vec<u32>>,
}

/// Renders views one after another into the same images, keeping every scratch buffer (projected
/// vertices, screen triangles, bins) between views: the form to use for many views, since it spares
/// the allocations and page faults of fresh buffers.
#[derive(Clone, Debug, Default)]
pub struct Renderer {
    images: Images,
    camera_space: Vec<Vec3>,
    projected: Vec<ProjectedVertex>,
    chunks: Vec<SetupChunk>,
}

/// Renders one view of `mesh`.
pub fn render(mesh: &RenderMesh, camera: &Camera, options: &RenderOptions) -> Result<Images, RenderError> {
    let mut renderer = Renderer::default();
    renderer.render(mesh, camera, options)?;
    Ok(renderer.images)
}

impl Renderer {
    /// Renders one view of `mesh`; the images stay valid until the next call.
    pub fn render(
        &mut self,
        mesh: &RenderMesh,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<&Images, RenderError> {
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
        let bands = height.div_ceil(BAND_ROWS);
        mesh.positions
            .par_iter()
            .map(|&p| {
                let c = camera.world_to_camera.transform_point3(p);
                let depth = -c.z;
                (c, ProjectedVertex { xy: camera.pixel_of(c), inv_depth: 1.0 / depth, depth })
            })
            .unzip_into_vecs(&mut self.camera_space, &mut self.projected);
        self.chunks.resize_with(mesh.triangles.len().div_ceil(SETUP_CHUNK), SetupChunk::default);
        let (camera_space, projected) = (&self.camera_space, &self.projected);
        self.chunks.par_iter_mut().zip(mesh.triangles.par_chunks(SETUP_CHUNK)).enumerate().for_each(
            |(chunk_index, (chunk, triangles))| {
                chunk.triangles.clear();
                chunk.clipped_corners.clear();
                chunk.bins.resize_with(bands, Vec::new);
                chunk.bins.iter_mut().for_each(Vec::clear);
                for (k, tri) in triangles.iter().enumerate() {
                    let id = (chunk_index * SETUP_CHUNK + k) as u32;
                    let first_new = chunk.triangles.len();
                    setup_triangle(camera, camera_space, projected, *tri, id, chunk);
                    for (index, t) in chunk.triangles.iter().enumerate().skip(first_new) {
                        let (first, last) = (t.y_first as usize / BAND_ROWS, t.y_last as usize / BAND_ROWS);
                        for bin in &mut chunk.bins[first..=last] {
                            bin.push(index as u32);
                        }
                    }
                }
            },
        );
        let images = &mut self.images;
        images.resize(camera.width, camera.height, &options.images);
        let band_pixels = BAND_ROWS * width;
        let mut color = images.color.chunks_mut(band_pixels);
        let mut normal = images.normal.chunks_mut(band_pixels);
        let mut depth = images.depth.chunks_mut(band_pixels);
        let mut mask = images.mask.chunks_mut(band_pixels);
        let mut triangle = images.triangle.chunks_mut(band_pixels);
        let mut barycentric = images.barycentric.chunks_mut(band_pixels);
        // Unrequested images have no chunks: their bands get empty slices.
        let outputs: Vec<BandImages> = (0..bands)
            .map(|_| BandImages {
                color: color.next().unwrap_or_default(),
                normal: normal.next().unwrap_or_default(),
                depth: depth.next().unwrap_or_default(),
                mask: mask.next().unwrap_or_default(),
                triangle: triangle.next().unwrap_or_default(),
                barycentric: barycentric.next().unwrap_or_default(),
            })
            .collect();
        let chunks = &self.chunks;
        outputs.into_par_iter().enumerate().for_each_init(
            || ZBuffer::new(band_pixels),
            |zbuffer, (band, out)| {
                let y0 = band * BAND_ROWS;
                let rows = BAND_ROWS.min(height - y0);
                let pixels = rows * width;
                zbuffer.depth[..pixels].fill(f32::INFINITY);
                zbuffer.triangle[..pixels].fill(NO_TRIANGLE);
                for chunk in chunks {
                    for &index in &chunk.bins[band] {
                        let t = &chunk.triangles[index as usize];
                        // `NOT_CLIPPED` is past the end of any list.
                        let corners = chunk.clipped_corners.get(t.clipped as usize);
                        rasterize(t, corners, zbuffer, rows, width, y0);
                    }
                }
                zbuffer.resolve(out, pixels, mesh, camera, options);
            },
        );
        Ok(&self.images)
    }
}

/// Clips a triangle to the near plane when it crosses it, projects it and appends the (0, 1 or 2)
/// screen triangles to `chunk.triangles`.
fn setup_triangle(
    camera: &Camera,
    camera_space: &[Vec3],
    projected: &[ProjectedVertex],
    tri: [u32; 3],
    id: u32,
    chunk: &mut SetupChunk,
) {
    let near = camera.near;
    let vertices = tri.map(|i| projected[i as usize]);
    let in_front = vertices.map(|v| v.depth >= near);
    if in_front == [true; 3] {
        // The common case: the corners as projected once per vertex.
        let xy = vertices.map(|v| v.xy);
        let inv_depth = Vec3::from_array(vertices.map(|v| v.inv_depth));
        if let Some(t) = screen_triangle(camera, xy, inv_depth, id, NOT_CLIPPED) {
            chunk.triangles.push(t);
        }
        return;
    }
    if !in_front.iter().any(|&f| f) {
        return;
    }
    // Sutherland-Hodgman against -z >= near, carrying barycentrics of the source triangle.
    // At most 4 corners survive clipping a triangle against one plane.
    let corners = tri.map(|i| camera_space[i as usize]);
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
    for k in 1..corners_kept - 1 {
        let v = [polygon[0], polygon[k], polygon[k + 1]];
        let xy = v.map(|(c, _)| camera.pixel_of(c));
        let inv_depth = Vec3::from_array(v.map(|(c, _)| 1.0 / -c.z));
        if let Some(t) = screen_triangle(camera, xy, inv_depth, id, chunk.clipped_corners.len() as u32) {
            chunk.triangles.push(t);
            chunk.clipped_corners.push(v.map(|(_, b)| b));
        }
    }
}

/// Edge functions and pixel bounds of a projected triangle; `None` when it covers no pixel centre.
fn screen_triangle(
    camera: &Camera,
    xy: [Vec2; 3],
    inv_depth: Vec3,
    triangle: u32,
    clipped: u32,
) -> Option<ScreenTriangle> {
    if !xy.iter().all(|p| p.is_finite()) {
        return None;
    }
    let (lo, hi) = (xy[0].min(xy[1]).min(xy[2]), xy[0].max(xy[1]).max(xy[2]));
    let (width, height) = (camera.width as f32, camera.height as f32);
    // Off-screen: nothing to draw.
    if hi.x < 0.5 || hi.y < 0.5 || lo.x > width - 0.5 || lo.y > height - 0.5 {
        return None;
    }
    let (x_first, x_last) = (first_pixel(lo.x), last_pixel(hi.x, camera.width));
    let (y_first, y_last) = (first_pixel(lo.y), last_pixel(hi.y, camera.height));
    // No pixel centre inside the bounding box.
    if x_first > x_last || y_first > y_last {
        return None;
    }
    let [a, b, c] = xy;
    let area = (b - a).perp_dot(c - a);
    if area == 0.0 || !area.is_finite() {
        return None;
    }
    let inv_area = 1.0 / area;
    // w_i(p) = ((p - q) x (r - q)) / area for the edge q -> r opposite corner i.
    let edge = |q: Vec2, r: Vec2| {
        let d = (r - q) * inv_area;
        (Vec2::new(-d.y, d.x), d.y * q.x - d.x * q.y)
    };
    // Image sides are at most `MAX_IMAGE_SIDE` (16384), so pixel indices fit in u16.
    Some(ScreenTriangle {
        edges: [edge(b, c), edge(c, a), edge(a, b)],
        inv_depth,
        triangle,
        clipped,
        x_first: x_first as u16,
        x_last: x_last as u16,
        y_first: y_first as u16,
        y_last: y_last as u16,
    })
}

/// First pixel whose centre is at or after `v` (ceil(v - 0.5), at least 0), for `v <= side - 0.5`.
/// Integer rounding: `f32::ceil` is a libm call on the baseline x86-64 target.
fn first_pixel(v: f32) -> u32 {
    let s = v - 0.5;
    if s <= 0.0 {
        return 0;
    }
    let below = s as u32;
    below + u32::from((below as f32) < s)
}

/// Last pixel whose centre is at or before `v` (floor(v - 0.5), at most `side - 1`), for `v >= 0.5`.
fn last_pixel(v: f32, side: u32) -> u32 {
    // Truncation is the floor here (v - 0.5 >= 0) and saturates for huge `v`.
    ((v - 0.5) as u32).min(side - 1)
}

/// One band's slices of the output images (empty for the images not requested).
struct BandImages<'a> {
    color: &'a mut [Vec3],
    normal: &'a mut [Vec3],
    depth: &'a mut [f32],
    mask: &'a mut [bool],
    triangle: &'a mut [u32],
    barycentric: &'a mut [Vec3],
}

/// A band's z-buffer: nearest depth, its triangle and barycentrics per pixel.
struct ZBuffer {
    depth: Vec<f32>,
    triangle: Vec<u32>,
    barycentric: Vec<Vec3>,
}

impl ZBuffer {
    fn new(pixels: usize) -> ZBuffer {
        ZBuffer {
            depth: vec![f32::INFINITY; pixels],
            triangle: vec![NO_TRIANGLE; pixels],
            barycentric: vec![Vec3::ZERO; pixels],
        }
    }

    /// Writes the band's first `pixels` pixels into the requested images: visible ones shaded once,
    /// the rest background.
    fn resolve(
        &self,
        out: BandImages,
        pixels: usize,
        mesh: &RenderMesh,
        camera: &Camera,
        options: &RenderOptions,
    ) {
        let triangle = &self.triangle[..pixels];
        if !(out.color.is_empty() && out.normal.is_empty()) {
            // Neighbouring pixels mostly show the same triangle: its corners are fetched once per run.
            let mut surface: Option<Surface> = None;
            for (k, &t) in triangle.iter().enumerate() {
                let (color, normal) = if t == NO_TRIANGLE {
                    (options.background, Vec3::ZERO)
                } else {
                    let s = match surface {
                        Some(s) if s.triangle == t => s,
                        _ => *surface.insert(Surface::new(mesh, t)),
                    };
                    s.shade(mesh, camera.eye, options, self.barycentric[k])
                };
                if let Some(c) = out.color.get_mut(k) {
                    *c = color;
                }
                if let Some(n) = out.normal.get_mut(k) {
                    *n = normal;
                }
            }
        }
        for (d, &z) in out.depth.iter_mut().zip(&self.depth) {
            *d = z;
        }
        for (m, &t) in out.mask.iter_mut().zip(triangle) {
            *m = t != NO_TRIANGLE;
        }
        for (id, &t) in out.triangle.iter_mut().zip(triangle) {
            *id = t;
        }
        for (b, (&t, &weights)) in out.barycentric.iter_mut().zip(triangle.iter().zip(&self.barycentric)) {
            // The z-buffer's barycentrics are stale where nothing was drawn.
            *b = if t == NO_TRIANGLE { Vec3::ZERO } else { weights };
        }
    }
}

/// Scan-converts one triangle into a band of `band_rows` rows starting at image row `y0`; `corners`
/// maps a clipped triangle's barycentrics to its source triangle's.
fn rasterize(
    t: &ScreenTriangle,
    corners: Option<&[Vec3; 3]>,
    zbuffer: &mut ZBuffer,
    band_rows: usize,
    width: usize,
    y0: usize,
) {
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
                zbuffer.barycentric[k] = match corners {
                    None => persp,
                    Some(c) => persp.x * c[0] + persp.y * c[1] + persp.z * c[2],
                };
            }
        }
    }
}

/// A visible triangle's corners and face normal, as shading needs them.
#[derive(Clone, Copy)]
struct Surface {
    triangle: u32,
    corners: [usize; 3],
    positions: [Vec3; 3],
    face_normal: Vec3,
}

impl Surface {
    fn new(mesh: &RenderMesh, triangle: u32) -> Surface {
        let corners = mesh.triangles[triangle as usize].map(|i| i as usize);
        let positions = corners.map(|i| mesh.positions[i]);
        let [p0, p1, p2] = positions;
        Surface { triangle, corners, positions, face_normal: (p1 - p0).cross(p2 - p0).normalize_or_zero() }
    }

    /// Colour and world normal of the fragment at barycentrics `bary`.
    fn shade(&self, mesh: &RenderMesh, eye: Vec3, options: &RenderOptions, bary: Vec3) -> (Vec3, Vec3) {
        let [c0, c1, c2] = self.corners;
        let blend = |values: &[Vec3]| bary.x * values[c0] + bary.y * values[c1] + bary.z * values[c2];
        let normal = mesh.normals.map(blend).and_then(Vec3::try_normalize).unwrap_or(self.face_normal);
        let base = mesh.colors.map_or(options.base_color, blend);
        let color = if options.shaded {
            let [p0, p1, p2] = self.positions;
            let point = bary.x * p0 + bary.y * p1 + bary.z * p2;
            let light = options.light_direction.unwrap_or(eye - point).normalize_or_zero();
            base * (options.ambient + (1.0 - options.ambient) * normal.dot(light).abs())
        } else {
            base
        };
        // `max`/`min` also turn a NaN from user colours into 0.
        (color.max(Vec3::ZERO).min(Vec3::ONE), normal)
    }
}

impl Images {
    /// Sizes the requested images to `width` x `height` (keeping stale pixels: the resolve writes every
    /// pixel) and empties the others.
    fn resize(&mut self, width: u32, height: u32, set: &ImageSet) {
        fn fit<T: Clone>(image: &mut Vec<T>, wanted: bool, count: usize, fill: T) {
            image.resize(if wanted { count } else { 0 }, fill);
        }
        let count = width as usize * height as usize;
        (self.width, self.height) = (width, height);
        fit(&mut self.color, set.color, count, Vec3::ZERO);
        fit(&mut self.normal, set.normal, count, Vec3::ZERO);
        fit(&mut self.depth, set.depth, count, f32::INFINITY);
        fit(&mut self.mask, set.mask, count, false);
        fit(&mut self.triangle, set.triangle, count, NO_TRIANGLE);
        fit(&mut self.barycentric, set.barycentric, count, Vec3::ZERO);
    }

    /// The colour image as 8-bit RGBA: alpha 255 on the surface and 0 elsewhere, or 255 everywhere
    /// when the mask was not rendered; `None` when the colour image was not rendered.
    pub fn color_rgba8(&self) -> Option<image::RgbaImage> {
        (!self.color.is_empty()).then(|| {
            image::RgbaImage::from_fn(self.width, self.height, |x, y| {
                let i = (y * self.width + x) as usize;
                let c = (self.color[i] * 255.0).round();
                let alpha = self.mask.get(i).map_or(255, |&covered| if covered { 255 } else { 0 });
                image::Rgba([c.x as u8, c.y as u8, c.z as u8, alpha])
            })
        })
    }

    /// Number of covered pixels (0 when the mask was not rendered).
    pub fn coverage(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }
}
