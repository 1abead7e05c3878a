//! Software rasteriser: cameras in, images out (colour, normal, depth, mask, triangle id, barycentrics),
//! each image optional (`RenderOptions::images`).
//!
//! Frame: Rigel's +Y-up right-handed frame. Cameras follow OpenGL: they look down their -Z axis with
//! +Y up; `world_to_camera` is the view matrix and `camera_to_world` its inverse (TRELLIS's
//! `transform_matrix`). `fov` is the full field of view across the image's larger side (TRELLIS's
//! `camera_angle_x` for its square renders). Pixel (x, y) has its centre at (x + 0.5, y + 0.5), row 0
//! at the top; images are row-major, `width * height` entries.
//!
//! Pipeline: once per mesh, [`RenderMesh::prepare`] checks it and computes its face normals; then per
//! view, vertices projected, a vector of vertices at a time; triangles set up (a vector of triangles
//! at a time, clipped against the near plane only when they cross it) and binned into bands
//! of `BAND_ROWS` rows, in parallel over fixed chunks of triangles, each chunk keeping its own bins; each
//! band rasterised independently (rayon) into a band-sized structure-of-arrays z-buffer (inverse view
//! depth, triangle, depth-weighted screen weights), a vector of pixels at a time, visiting the chunks in
//! order, then resolved: depth and perspective-correct barycentrics recovered with one division per
//! pixel, visible pixels shaded once (deferred), the rest set to background, and only the requested
//! images written, while the band is in cache. Projection, setup and scan conversion are the SIMD
//! kernels of `rigel_kernels::raster`; the resolve (depth, barycentrics, mask, triangle, colour and
//! normal from the face normals, or from vertex attributes gathered straight from the mesh) and the
//! face normals are those of `rigel_kernels::shade`. Both faces are drawn. Ties keep the lower triangle
//! index (a band sees its triangles in index order and replaces only on strictly nearer depth), so
//! images are identical for any thread count. A `Renderer` keeps the images, projected vertices, screen
//! triangles, bins and one band z-buffer per worker thread across views; only the list of band slices
//! is allocated per view.

pub mod camera;
pub mod preview;

pub use camera::{hammersley_cameras, Camera, MAX_IMAGE_SIDE};

use glam::Vec3;
use rayon::prelude::*;
use rigel_kernels::raster::{
    self, BandBuffer, ClippedCorners, ProjectedVertex, Projection, ScreenTriangle, SetupBatch, Viewport,
};
use rigel_kernels::shade::{self, Lighting, ShadeMesh};
use std::sync::Mutex;

/// Rows per band of the parallel rasteriser (fixed, so the split never depends on the thread count;
/// small enough that a band's z-buffer stays in cache, tall enough that few small triangles straddle two).
const BAND_ROWS: usize = 16;
/// Triangles (and vertices) per setup (and projection) work item.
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
    #[error("cannot encode the PNG: {0}")]
    Encode(String),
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

impl<'a> RenderMesh<'a> {
    /// Checks the mesh (finite positions, vertex indices in range, attributes one per vertex) and
    /// computes its face normals: the per-mesh work of every view, done once however many views follow.
    pub fn prepare(&self) -> Result<PreparedMesh<'a>, RenderError> {
        crate::geometry::validate_mesh(self.positions, self.triangles)?;
        let vertices = self.positions.len();
        for (attribute, len) in
            [("normals", self.normals.map(<[_]>::len)), ("colors", self.colors.map(<[_]>::len))]
        {
            if let Some(got) = len.filter(|&n| n != vertices) {
                return Err(RenderError::AttributeSize { attribute, got, vertices });
            }
        }
        let mut face_normals = vec![[0.0; 3]; self.triangles.len()];
        let positions = bytemuck::cast_slice(self.positions);
        face_normals
            .par_chunks_mut(SETUP_CHUNK)
            .zip(self.triangles.par_chunks(SETUP_CHUNK))
            .for_each(|(normals, triangles)| shade::face_normals(positions, triangles, normals));
        Ok(PreparedMesh { mesh: *self, face_normals })
    }
}

/// A mesh checked for rendering, with its unit face normals (0 for degenerate triangles): make it once
/// ([`RenderMesh::prepare`]) and render it from any number of cameras.
#[derive(Clone, Debug)]
pub struct PreparedMesh<'a> {
    mesh: RenderMesh<'a>,
    face_normals: Vec<[f32; 3]>,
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
pub use rigel_kernels::raster::NO_TRIANGLE;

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

/// The screen triangles set up from one chunk of `SETUP_CHUNK` source triangles.
#[derive(Clone, Debug, Default)]
struct SetupChunk {
    triangles: Vec<ScreenTriangle>,
    /// Each clipped screen triangle's corners as barycentrics of its source triangle.
    clipped_corners: Vec<ClippedCorners>,
    /// The indices into `triangles` of those touching each band, in triangle order: band b's are
    /// `binned[bin_starts[b]..bin_starts[b + 1]]`.
    binned: Vec<u32>,
    bin_starts: Vec<usize>,
    /// Scratch of `bin`: the triangles as runs of neighbours touching the same bands.
    runs: Vec<BandRun>,
}

/// Consecutive screen triangles touching the same bands, `first..end`.
#[derive(Clone, Copy, Debug)]
struct BandRun {
    first: usize,
    end: usize,
    triangles: usize,
}

impl SetupChunk {
    /// Bins the triangles into `bands` bands (a counting sort, stable in triangle order).
    ///
    /// Neighbouring triangles mostly touch the same bands: one pass over the triangles groups them into
    /// runs touching the same bands, and the counts and the fill then go run by run (each band gets a
    /// run's consecutive indices at once), so the triangles are read once and no counter in memory is
    /// updated per triangle (each such update would wait on the last one's store).
    fn bin(&mut self, bands: usize) {
        self.runs.clear();
        for t in &self.triangles {
            let (first, end) = (t.y_first as usize / BAND_ROWS, t.y_last as usize / BAND_ROWS + 1);
            match self.runs.last_mut() {
                Some(run) if (run.first, run.end) == (first, end) => run.triangles += 1,
                _ => self.runs.push(BandRun { first, end, triangles: 1 }),
            }
        }
        // A run covers consecutive bands: count them with a difference array (+triangles at its first
        // band, -triangles past its last, wrapping), whose running sum is the per-band count.
        let starts = &mut self.bin_starts;
        starts.clear();
        starts.resize(bands + 1, 0);
        for run in &self.runs {
            starts[run.first] = starts[run.first].wrapping_add(run.triangles);
            starts[run.end] = starts[run.end].wrapping_sub(run.triangles);
        }
        // Running sums twice: counts, then (shifted by one band) where each band's run starts.
        let (mut count, mut start) = (0usize, 0usize);
        for slot in starts.iter_mut() {
            count = count.wrapping_add(*slot);
            *slot = start;
            start += count;
        }
        self.binned.resize(starts[bands], 0);
        // Fill each band from its start on, then shift the starts back.
        let mut first_index = 0;
        for run in &self.runs {
            for band_start in &mut starts[run.first..run.end] {
                let slots = &mut self.binned[*band_start..][..run.triangles];
                for (slot, index) in slots.iter_mut().zip(first_index as u32..) {
                    *slot = index;
                }
                *band_start += run.triangles;
            }
            first_index += run.triangles;
        }
        starts.copy_within(..bands, 1);
        starts[0] = 0;
    }

    fn bin_of(&self, band: usize) -> raster::Bin<'_> {
        raster::Bin {
            triangles: &self.triangles,
            indices: &self.binned[self.bin_starts[band]..self.bin_starts[band + 1]],
            clipped_corners: &self.clipped_corners,
        }
    }
}

/// Renders views one after another into the same images, keeping every scratch buffer (projected
/// vertices, screen triangles, bins, band z-buffers) between views: the form to use for many views, since
/// it spares the allocations and page faults of fresh buffers.
#[derive(Clone, Debug, Default)]
pub struct Renderer {
    images: Images,
    projected: Vec<ProjectedVertex>,
    chunks: Vec<SetupChunk>,
    band_buffers: WorkerBandBuffers,
}

/// One band z-buffer per rayon worker, indexed by `rayon::current_thread_index` (each lock is only
/// ever taken by its own worker, so it never waits).
#[derive(Debug, Default)]
struct WorkerBandBuffers(Vec<Mutex<BandBuffer>>);

impl Clone for WorkerBandBuffers {
    /// Fresh scratch: a z-buffer's contents never outlive one band.
    fn clone(&self) -> Self {
        WorkerBandBuffers::default()
    }
}

/// Renders one view of `mesh`.
pub fn render(mesh: &RenderMesh, camera: &Camera, options: &RenderOptions) -> Result<Images, RenderError> {
    let mut renderer = Renderer::default();
    renderer.render(&mesh.prepare()?, camera, options)?;
    Ok(renderer.images)
}

impl Renderer {
    /// Renders one view of `prepared`; the images stay valid until the next call.
    pub fn render(
        &mut self,
        prepared: &PreparedMesh,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<&Images, RenderError> {
        // Camera fields are public: a camera not made by `Camera::look_at` may have any size.
        camera::check_image_size(camera.width, camera.height)?;
        let mesh = &prepared.mesh;
        let vertices = mesh.positions.len();
        let (width, height) = (camera.width as usize, camera.height as usize);
        let bands = height.div_ceil(BAND_ROWS);
        let projection = camera.projection();
        self.projected.resize(vertices, [0.0; 4]);
        let positions: &[[f32; 3]] = bytemuck::cast_slice(mesh.positions);
        self.projected
            .par_chunks_mut(SETUP_CHUNK)
            .zip(positions.par_chunks(SETUP_CHUNK))
            .for_each(|(projected, positions)| raster::project(&projection, positions, projected));
        self.chunks.resize_with(mesh.triangles.len().div_ceil(SETUP_CHUNK), SetupChunk::default);
        let projected = &self.projected;
        self.chunks.par_iter_mut().zip(mesh.triangles.par_chunks(SETUP_CHUNK)).enumerate().for_each(
            |(chunk_index, (chunk, sources))| {
                chunk.triangles.clear();
                chunk.clipped_corners.clear();
                let first_id = (chunk_index * SETUP_CHUNK) as u32;
                // Image sides are at most `MAX_IMAGE_SIDE` (16384), so they fit in u16.
                let viewport =
                    Viewport { width: camera.width as u16, height: camera.height as u16, near: camera.near };
                let batch = SetupBatch { vertices: projected, triangles: sources, first_id };
                let clipped_corners = &mut chunk.clipped_corners;
                raster::setup_triangles(batch, viewport, &mut chunk.triangles, |k, triangles| {
                    let clip = Clip { projection, viewport, positions };
                    clip.triangle(sources[k], first_id + k as u32, triangles, clipped_corners)
                });
                chunk.bin(bands);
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
        let outputs: Vec<shade::BandImages> = (0..bands)
            .map(|_| shade::BandImages {
                color: bytemuck::cast_slice_mut(color.next().unwrap_or_default()),
                normal: bytemuck::cast_slice_mut(normal.next().unwrap_or_default()),
                depth: depth.next().unwrap_or_default(),
                barycentric: bytemuck::cast_slice_mut(barycentric.next().unwrap_or_default()),
                mask: mask.next().unwrap_or_default(),
                triangle: triangle.next().unwrap_or_default(),
            })
            .collect();
        let shade_mesh = ShadeMesh::new(
            mesh.triangles,
            &prepared.face_normals,
            mesh.normals.map(bytemuck::cast_slice),
            mesh.colors.map(bytemuck::cast_slice),
        );
        let lighting = Lighting {
            eye_directions: camera.eye_directions(),
            light_direction: options.light_direction.map(|d| d.to_array()),
            ambient: options.ambient,
            shaded: options.shaded,
            base_color: options.base_color.to_array(),
            background: options.background.to_array(),
        };
        let chunks = &self.chunks;
        let workers = &mut self.band_buffers.0;
        workers.resize_with(rayon::current_num_threads(), Mutex::default);
        let workers = &*workers;
        outputs.into_par_iter().enumerate().for_each(|(band, out)| {
            let worker = rayon::current_thread_index().unwrap_or(0) % workers.len();
            let mut zbuffer = workers[worker].lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            let y0 = band * BAND_ROWS;
            let rows = BAND_ROWS.min(height - y0);
            zbuffer.clear(width, BAND_ROWS, rows);
            for chunk in chunks {
                raster::rasterize(&mut zbuffer, y0, rows, chunk.bin_of(band));
            }
            shade::resolve(&zbuffer, y0, rows * width, &shade_mesh, &lighting, out);
        });
        Ok(&self.images)
    }
}

/// The near-plane clipper of one view.
struct Clip<'a> {
    projection: Projection,
    viewport: Viewport,
    positions: &'a [[f32; 3]],
}

impl Clip<'_> {
    /// Clips source triangle `tri` (index `id`), which crosses the near plane, against it, projects the
    /// (1 or 2) pieces and appends those covering pixel centres to `triangles`, their corners (as
    /// barycentrics of the source triangle) to `clipped_corners`.
    fn triangle(
        &self,
        tri: [u32; 3],
        id: u32,
        triangles: &mut Vec<ScreenTriangle>,
        clipped_corners: &mut Vec<ClippedCorners>,
    ) {
        let (projection, viewport) = (&self.projection, self.viewport);
        let near = viewport.near;
        // Few triangles cross the near plane: their corners are moved to camera space again here
        // rather than kept for every vertex (by the same arithmetic, so they are classified as setup
        // classified them).
        let corners = tri.map(|i| Vec3::from(projection.to_camera(self.positions[i as usize])));
        let in_front = corners.map(|c| -c.z >= near);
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
                polygon[corners_kept] =
                    (corners[a].lerp(corners[b], t), Vec3::AXES[a].lerp(Vec3::AXES[b], t));
                corners_kept += 1;
            }
        }
        for k in 1..corners_kept - 1 {
            let v = [polygon[0], polygon[k], polygon[k + 1]];
            let projected = v.map(|(c, _)| projection.camera_point(c.to_array()));
            if let Some(t) = raster::screen_triangle(projected, id, (viewport.width, viewport.height)) {
                triangles.push(ScreenTriangle { clipped: clipped_corners.len() as u32, ..t });
                clipped_corners.push(v.map(|(_, b)| b.to_array()));
            }
        }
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
