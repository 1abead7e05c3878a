//! Bounding-volume hierarchy over triangles: closest point (with barycentrics), ray casting
//! (first hit, any hit) and inside/outside via the generalised winding number.
//!
//! Build: binned SAH (16 bins on each axis), iterative (no recursion on user data), leaves of at
//! most `MAX_LEAF` triangles unless their centroids coincide. Children of a node are stored next to
//! each other (`left`, `left + 1`), always after their parent, so bottom-up passes run in reverse order.
//! Triangle corners are copied into leaf order for cache-friendly traversal.
//!
//! Winding number (Barill et al. 2018, "Fast winding numbers"): exact solid angles near the query, a
//! dipole (the node's area vector at its area centroid) for nodes farther than `WINDING_BETA` times
//! their radius. Accuracy: within ~2% of the exact sum (tested), ample for the 1/2 threshold.
//! (A linear-moment term alone makes curved patches worse; the next useful order is quadratic.) It is ~1 inside a closed outward-facing mesh, ~0 outside, and
//! degrades gracefully on open or self-intersecting meshes; `is_inside` thresholds it at 1/2.

use super::{corners, validate_mesh, GeometryError};
use glam::Vec3;

const MAX_LEAF: usize = 4;
const BINS: usize = 16;
/// Far-field criterion of the winding-number traversal: distance > beta * node radius.
const WINDING_BETA: f32 = 2.5;

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: Vec3,
    hi: Vec3,
    /// Leaf: first triangle (leaf order). Internal: index of the left child (right = left + 1).
    first: u32,
    /// Triangles in a leaf; 0 for an internal node.
    count: u32,
}

/// Far-field expansion of one node's triangles for the winding number.
#[derive(Clone, Copy, Debug)]
struct WindingNode {
    /// Sum of the triangles' area vectors a_t (area times unit normal).
    area_normal: Vec3,
    /// Area-weighted centroid c of the node's triangles (box centre if the area is zero).
    centre: Vec3,
    /// Bound on the distance from `centre` to any point of the node's triangles.
    radius: f32,
}

/// A triangle BVH. Triangle indices in query results refer to the input triangle list.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    winding: Vec<WindingNode>,
    triangles: Vec<[Vec3; 3]>,
    triangle_ids: Vec<u32>,
}

/// Nearest surface point to a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoint {
    pub point: Vec3,
    pub distance: f32,
    pub triangle: u32,
    /// Weights of the triangle's three corners; they sum to 1 and `point = sum w_i * corner_i`.
    pub barycentric: Vec3,
}

/// Intersection of a ray with a triangle, at `origin + t * direction`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    pub t: f32,
    pub triangle: u32,
    pub barycentric: Vec3,
    /// True when the ray meets the counter-clockwise (outside) face.
    pub front_face: bool,
}

#[derive(Clone, Copy)]
struct Bin {
    lo: Vec3,
    hi: Vec3,
    count: usize,
}

impl Bin {
    const EMPTY: Bin = Bin { lo: Vec3::splat(f32::INFINITY), hi: Vec3::splat(f32::NEG_INFINITY), count: 0 };
}

fn half_area(lo: Vec3, hi: Vec3) -> f32 {
    let d = (hi - lo).max(Vec3::ZERO);
    d.x * d.y + d.y * d.z + d.z * d.x
}

impl Bvh {
    /// Builds the hierarchy. Errors on an empty mesh, out-of-range indices or non-finite positions.
    pub fn build(positions: &[Vec3], triangles: &[[u32; 3]]) -> Result<Bvh, GeometryError> {
        validate_mesh(positions, triangles)?;
        if triangles.is_empty() {
            return Err(GeometryError::EmptyMesh);
        }
        let corner_list: Vec<[Vec3; 3]> = triangles.iter().map(|&t| corners(positions, t)).collect();
        let centroids: Vec<Vec3> = corner_list.iter().map(|c| (c[0] + c[1] + c[2]) / 3.0).collect();
        let boxes: Vec<(Vec3, Vec3)> =
            corner_list.iter().map(|c| (c[0].min(c[1]).min(c[2]), c[0].max(c[1]).max(c[2]))).collect();
        let mut order: Vec<u32> = (0..triangles.len() as u32).collect();
        let mut nodes = vec![Node { lo: Vec3::ZERO, hi: Vec3::ZERO, first: 0, count: 0 }];
        let mut tasks = vec![(0usize, 0usize, triangles.len())];
        while let Some((node_index, start, end)) = tasks.pop() {
            let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
            let (mut clo, mut chi) = (lo, hi);
            for &t in &order[start..end] {
                for &c in &corner_list[t as usize] {
                    lo = lo.min(c);
                    hi = hi.max(c);
                }
                clo = clo.min(centroids[t as usize]);
                chi = chi.max(centroids[t as usize]);
            }
            nodes[node_index].lo = lo;
            nodes[node_index].hi = hi;
            let count = end - start;
            let split = if count > 1 {
                best_split(&order[start..end], &centroids, &boxes, clo, chi, lo, hi)
            } else {
                None
            };
            // Split when the leaf would be too big, or when the SAH prices splitting below a leaf.
            let split = split.filter(|&(_, _, cost)| count > MAX_LEAF || cost < count as f32);
            let Some((axis, bin_of_split, _)) = split else {
                nodes[node_index].first = start as u32;
                nodes[node_index].count = count as u32;
                continue;
            };
            let scale = BINS as f32 / (chi[axis] - clo[axis]);
            let bin = |t: u32| (((centroids[t as usize][axis] - clo[axis]) * scale) as usize).min(BINS - 1);
            let mut mid = start;
            for i in start..end {
                if bin(order[i]) < bin_of_split {
                    order.swap(i, mid);
                    mid += 1;
                }
            }
            let left = nodes.len();
            nodes[node_index].first = left as u32;
            nodes.push(nodes[node_index]);
            nodes.push(nodes[node_index]);
            tasks.push((left + 1, mid, end));
            tasks.push((left, start, mid));
        }
        let ordered: Vec<[Vec3; 3]> = order.iter().map(|&t| corner_list[t as usize]).collect();
        let winding = fit_winding(&nodes, &ordered);
        Ok(Bvh { nodes, winding, triangles: ordered, triangle_ids: order })
    }

    /// Number of triangles indexed.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Always false: building an empty BVH is an error.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Bounds of the whole mesh.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        (self.nodes[0].lo, self.nodes[0].hi)
    }

    /// The surface point nearest to `query` (ties: the first one met in traversal order).
    pub fn closest_point(&self, query: Vec3) -> ClosestPoint {
        let mut best =
            ClosestPoint { point: Vec3::ZERO, distance: f32::INFINITY, triangle: 0, barycentric: Vec3::X };
        let mut best_sq = f32::INFINITY;
        let mut stack = Vec::with_capacity(64);
        stack.push(0usize);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            if box_distance_sq(node.lo, node.hi, query) > best_sq {
                continue;
            }
            if node.count > 0 {
                for i in node.first as usize..(node.first + node.count) as usize {
                    let (point, barycentric) = closest_point_on_triangle(query, &self.triangles[i]);
                    let d = (point - query).length_squared();
                    if d < best_sq {
                        best_sq = d;
                        best = ClosestPoint {
                            point,
                            distance: 0.0,
                            triangle: self.triangle_ids[i],
                            barycentric,
                        };
                    }
                }
            } else {
                let (l, r) = (node.first as usize, node.first as usize + 1);
                let dl = box_distance_sq(self.nodes[l].lo, self.nodes[l].hi, query);
                let dr = box_distance_sq(self.nodes[r].lo, self.nodes[r].hi, query);
                // Push the farther child first so the nearer one is searched first.
                if dl <= dr {
                    stack.extend([r, l]);
                } else {
                    stack.extend([l, r]);
                }
            }
        }
        best.distance = best_sq.sqrt();
        best
    }

    /// The nearest intersection with `t` in `[0, t_max]`, both faces counted.
    pub fn ray_first_hit(&self, origin: Vec3, direction: Vec3, t_max: f32) -> Option<RayHit> {
        let inv = direction.recip();
        let mut best: Option<RayHit> = None;
        let mut t_best = t_max;
        let mut stack = Vec::with_capacity(64);
        stack.push(0usize);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            if ray_box(node.lo, node.hi, origin, inv, t_best).is_none() {
                continue;
            }
            if node.count > 0 {
                for i in node.first as usize..(node.first + node.count) as usize {
                    if let Some((t, barycentric, front_face)) =
                        ray_triangle(origin, direction, &self.triangles[i])
                    {
                        if t <= t_best && best.is_none_or(|b| t < b.t) {
                            t_best = t;
                            best =
                                Some(RayHit { t, triangle: self.triangle_ids[i], barycentric, front_face });
                        }
                    }
                }
            } else {
                let (l, r) = (node.first as usize, node.first as usize + 1);
                let tl = ray_box(self.nodes[l].lo, self.nodes[l].hi, origin, inv, t_best);
                let tr = ray_box(self.nodes[r].lo, self.nodes[r].hi, origin, inv, t_best);
                match (tl, tr) {
                    (Some(a), Some(b)) if a <= b => stack.extend([r, l]),
                    (Some(_), Some(_)) => stack.extend([l, r]),
                    (Some(_), None) => stack.push(l),
                    (None, Some(_)) => stack.push(r),
                    (None, None) => {}
                }
            }
        }
        best
    }

    /// Whether the ray meets any triangle with `t` in `[0, t_max]` (stops at the first one found).
    pub fn ray_any_hit(&self, origin: Vec3, direction: Vec3, t_max: f32) -> bool {
        let inv = direction.recip();
        let mut stack = Vec::with_capacity(64);
        stack.push(0usize);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            if ray_box(node.lo, node.hi, origin, inv, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                let hit = (node.first as usize..(node.first + node.count) as usize).any(|i| {
                    ray_triangle(origin, direction, &self.triangles[i]).is_some_and(|(t, _, _)| t <= t_max)
                });
                if hit {
                    return true;
                }
            } else {
                stack.extend([node.first as usize, node.first as usize + 1]);
            }
        }
        false
    }

    /// Generalised winding number at `query`: about 1 inside a closed outward-facing surface, 0 outside.
    pub fn winding_number(&self, query: Vec3) -> f32 {
        let mut total = 0.0f64;
        let mut stack = Vec::with_capacity(64);
        stack.push(0usize);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            let far = &self.winding[n];
            let r = far.centre - query;
            let distance = r.length();
            if node.count == 0 && distance > WINDING_BETA * far.radius {
                // Dipole: the node's area vector seen from the query as one patch at its centroid.
                total += (far.area_normal.dot(r) / (distance * distance * distance)) as f64;
            } else if node.count > 0 {
                for i in node.first as usize..(node.first + node.count) as usize {
                    total += solid_angle(query, &self.triangles[i]);
                }
            } else {
                stack.extend([node.first as usize, node.first as usize + 1]);
            }
        }
        (total / (4.0 * std::f64::consts::PI)) as f32
    }

    /// Inside/outside by the winding number (threshold 1/2); robust to holes and overlaps.
    pub fn is_inside(&self, query: Vec3) -> bool {
        self.winding_number(query) > 0.5
    }
}

/// Bottom-up (children follow parents): winding-number expansions for every node.
fn fit_winding(nodes: &[Node], triangles: &[[Vec3; 3]]) -> Vec<WindingNode> {
    let empty = WindingNode { area_normal: Vec3::ZERO, centre: Vec3::ZERO, radius: 0.0 };
    let mut winding = vec![empty; nodes.len()];
    let mut areas = vec![0.0f32; nodes.len()];
    // Parts (area vector, area, centroid) combined into one node.
    let mut parts: Vec<(Vec3, f32, Vec3)> = Vec::with_capacity(MAX_LEAF.max(2));
    for n in (0..nodes.len()).rev() {
        let node = nodes[n];
        parts.clear();
        if node.count > 0 {
            for c in &triangles[node.first as usize..(node.first + node.count) as usize] {
                let an = 0.5 * (c[1] - c[0]).cross(c[2] - c[0]);
                parts.push((an, an.length(), (c[0] + c[1] + c[2]) / 3.0));
            }
        } else {
            for child in [node.first as usize, node.first as usize + 1] {
                let w = &winding[child];
                parts.push((w.area_normal, areas[child], w.centre));
            }
        }
        let area: f32 = parts.iter().map(|p| p.1).sum();
        let centre = if area > 0.0 {
            parts.iter().map(|p| p.1 * p.2).sum::<Vec3>() / area
        } else {
            0.5 * (node.lo + node.hi)
        };
        let area_normal: Vec3 = parts.iter().map(|p| p.0).sum();
        // Every point of the node lies in its box, so the farthest box corner bounds the radius.
        let far = (centre - node.lo).abs().max((node.hi - centre).abs());
        winding[n] = WindingNode { area_normal, centre, radius: far.length() };
        areas[n] = area;
    }
    winding
}

/// Best binned-SAH split of `tris`: (axis, first bin of the right side, cost in triangle units).
fn best_split(
    tris: &[u32],
    centroids: &[Vec3],
    boxes: &[(Vec3, Vec3)],
    clo: Vec3,
    chi: Vec3,
    lo: Vec3,
    hi: Vec3,
) -> Option<(usize, usize, f32)> {
    let parent_area = half_area(lo, hi).max(f32::MIN_POSITIVE);
    let mut best: Option<(usize, usize, f32)> = None;
    for axis in 0..3 {
        let extent = chi[axis] - clo[axis];
        if extent.is_nan() || extent <= 0.0 {
            continue;
        }
        let scale = BINS as f32 / extent;
        let mut bins = [Bin::EMPTY; BINS];
        for &t in tris {
            let b = (((centroids[t as usize][axis] - clo[axis]) * scale) as usize).min(BINS - 1);
            let (tlo, thi) = boxes[t as usize];
            bins[b].count += 1;
            bins[b].lo = bins[b].lo.min(tlo);
            bins[b].hi = bins[b].hi.max(thi);
        }
        let mut right_area = [0.0f32; BINS];
        let mut right_count = [0usize; BINS];
        let mut right = Bin::EMPTY;
        for b in (1..BINS).rev() {
            right.lo = right.lo.min(bins[b].lo);
            right.hi = right.hi.max(bins[b].hi);
            right.count += bins[b].count;
            right_area[b] = half_area(right.lo, right.hi);
            right_count[b] = right.count;
        }
        let mut left = Bin::EMPTY;
        for b in 1..BINS {
            left.lo = left.lo.min(bins[b - 1].lo);
            left.hi = left.hi.max(bins[b - 1].hi);
            left.count += bins[b - 1].count;
            if left.count == 0 || right_count[b] == 0 {
                continue;
            }
            let cost = 1.0
                + (half_area(left.lo, left.hi) * left.count as f32 + right_area[b] * right_count[b] as f32)
                    / parent_area;
            if best.is_none_or(|(_, _, c)| cost < c) {
                best = Some((axis, b, cost));
            }
        }
    }
    best
}

/// Squared distance from `p` to the box (0 inside).
fn box_distance_sq(lo: Vec3, hi: Vec3, p: Vec3) -> f32 {
    (lo - p).max(p - hi).max(Vec3::ZERO).length_squared()
}

/// Slab test: entry distance of the ray into the box if it meets it within `[0, t_max]`.
fn ray_box(lo: Vec3, hi: Vec3, origin: Vec3, inv_direction: Vec3, t_max: f32) -> Option<f32> {
    let t0 = (lo - origin) * inv_direction;
    let t1 = (hi - origin) * inv_direction;
    // `min`/`max` drop NaN (0 * inf for an axis-parallel ray on a slab plane), keeping the slab open.
    let t_near = t0.min(t1).max_element().max(0.0);
    let t_far = t0.max(t1).min_element().min(t_max);
    (t_near <= t_far).then_some(t_near)
}

/// Möller-Trumbore, both faces: (t >= 0, barycentrics, front face) or `None`.
pub fn ray_triangle(origin: Vec3, direction: Vec3, c: &[Vec3; 3]) -> Option<(f32, Vec3, bool)> {
    let e1 = c[1] - c[0];
    let e2 = c[2] - c[0];
    let p = direction.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv_det = 1.0 / det;
    let s = origin - c[0];
    let u = s.dot(p) * inv_det;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = direction.dot(q) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(q) * inv_det;
    (t >= 0.0).then_some((t, Vec3::new(1.0 - u - v, u, v), det > 0.0))
}

/// Closest point on a triangle and its barycentrics (Ericson, Real-Time Collision Detection 5.1.5).
pub fn closest_point_on_triangle(p: Vec3, c: &[Vec3; 3]) -> (Vec3, Vec3) {
    let (a, b, cc) = (c[0], c[1], c[2]);
    let ab = b - a;
    let ac = cc - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, Vec3::X);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, Vec3::Y);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + v * ab, Vec3::new(1.0 - v, v, 0.0));
    }
    let cp = p - cc;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (cc, Vec3::Z);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + w * ac, Vec3::new(1.0 - w, 0.0, w));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + w * (cc - b), Vec3::new(0.0, 1.0 - w, w));
    }
    let denom = va + vb + vc;
    if denom.is_nan() || denom <= 0.0 {
        // Degenerate (zero-area) triangle missed by the edge regions: fall back to its corners.
        let best =
            (0..3).min_by(|&i, &j| (c[i] - p).length_squared().total_cmp(&(c[j] - p).length_squared()));
        let i = best.unwrap_or(0);
        return (c[i], Vec3::AXES[i]);
    }
    let v = vb / denom;
    let w = vc / denom;
    (a + ab * v + ac * w, Vec3::new(1.0 - v - w, v, w))
}

/// Signed solid angle of a triangle seen from `q` (Van Oosterom-Strackee), in f64;
/// positive when `q` is behind the counter-clockwise face.
pub fn solid_angle(q: Vec3, c: &[Vec3; 3]) -> f64 {
    let a = (c[0] - q).as_dvec3();
    let b = (c[1] - q).as_dvec3();
    let cc = (c[2] - q).as_dvec3();
    let (la, lb, lc) = (a.length(), b.length(), cc.length());
    let numerator = a.dot(b.cross(cc));
    let denominator = la * lb * lc + a.dot(b) * lc + a.dot(cc) * lb + b.dot(cc) * la;
    if numerator == 0.0 && denominator <= 0.0 {
        // On the triangle's plane, inside or on it: no defined angle, contributes nothing.
        return 0.0;
    }
    2.0 * numerator.atan2(denominator)
}
