//! Family recipes for [`super::generate`]: skeleton layout, joint names and body parts, in a frame with +Y
//! up, the creature facing +Z and its left side on +X, roughly one unit tall or long (normalised later).
//!
//! Names: humanoids use Mixamo's (without the `mixamorig:` prefix: Hips, Spine, LeftUpLeg, LeftForeArm...);
//! other families use descriptive names with left/right and an index from the body outwards (Tail3,
//! WingL2, FrontLeftLeg1, LegR2_3, Tentacle4_2, Arm2).

use super::{mirror, Builder, Pose};
use glam::Vec3;

/// The creature families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Humanoid,
    Quadruped,
    Bird,
    Fish,
    Snake,
    Insect,
    Tentacled,
    MultiArmed,
    Machine,
}

impl Family {
    pub const ALL: [Family; 9] = [
        Family::Humanoid,
        Family::Quadruped,
        Family::Bird,
        Family::Fish,
        Family::Snake,
        Family::Insect,
        Family::Tentacled,
        Family::MultiArmed,
        Family::Machine,
    ];

    /// The command-line and manifest name.
    pub fn name(self) -> &'static str {
        match self {
            Family::Humanoid => "humanoid",
            Family::Quadruped => "quadruped",
            Family::Bird => "bird",
            Family::Fish => "fish",
            Family::Snake => "snake",
            Family::Insect => "insect",
            Family::Tentacled => "tentacled",
            Family::MultiArmed => "multi_armed",
            Family::Machine => "machine",
        }
    }

    pub fn from_name(name: &str) -> Option<Family> {
        Family::ALL.into_iter().find(|f| f.name() == name)
    }

    pub(super) fn build(self, b: &mut Builder, pose: Pose) {
        match self {
            Family::Humanoid => humanoid(b, pose, 1, false),
            Family::MultiArmed => {
                let pairs = b.count(2, 3);
                let tail = b.chance(0.7);
                humanoid(b, pose, pairs, tail)
            }
            Family::Quadruped => quadruped(b, pose),
            Family::Bird => bird(b, pose),
            Family::Fish => fish(b),
            Family::Snake => snake(b),
            Family::Insect => insect(b, pose),
            Family::Tentacled => tentacled(b, pose),
            Family::Machine => machine(b, pose),
        }
    }
}

fn names(prefix: &str, count: usize) -> Vec<String> {
    (1..=count).map(|k| format!("{prefix}{k}")).collect()
}

/// Points from `start` along `direction` (normalised) at the cumulative `lengths`.
fn along(start: Vec3, direction: Vec3, lengths: &[f32]) -> Vec<Vec3> {
    let d = direction.normalize_or_zero();
    let mut at = start;
    lengths
        .iter()
        .map(|&l| {
            at += d * l;
            at
        })
        .collect()
}

/// Arm angle below horizontal for a pose.
fn arm_drop(b: &mut Builder, pose: Pose) -> f32 {
    match pose {
        Pose::T => b.range(-0.05, 0.08),
        Pose::A => b.range(0.6, 0.8),
        Pose::Relaxed => b.range(1.1, 1.35),
    }
}

/// Bipeds: Mixamo-named body, `arm_pairs` pairs of arms (extra pairs get a numeric suffix) and an
/// optional tail.
fn humanoid(b: &mut Builder, pose: Pose, arm_pairs: usize, tail: bool) {
    let leg = b.range(0.42, 0.52);
    let torso = b.range(0.26, 0.34);
    let hip_width = b.range(0.07, 0.1);
    let shoulder_width = b.range(0.13, 0.19);
    let arm = b.range(0.26, 0.34);
    let head = b.range(0.09, 0.12);
    let girth = b.range(0.8, 1.3);
    let hips = b.joint("Hips", None, Vec3::new(0.0, leg, 0.0));
    let spine_count = b.count(2, 3);
    let spine_names: Vec<String> =
        ["Spine", "Spine1", "Spine2"][..spine_count].iter().map(|s| s.to_string()).collect();
    let spine_points =
        along(Vec3::new(0.0, leg, 0.0), Vec3::Y, &vec![torso * 0.85 / spine_count as f32; spine_count]);
    let spine = b.chain(&spine_names, hips, &spine_points, &vec![0.0; spine_count], false);
    let chest = *spine.last().expect("two or more spine joints");
    b.ellipsoid(Vec3::new(0.0, leg + torso * 0.45, 0.0), Vec3::new(0.12 * girth, torso * 0.55, 0.08 * girth));
    let neck_base = b.position(chest) + Vec3::Y * torso * 0.15;
    let neck = b.joint("Neck", Some(chest), neck_base);
    let head_joint = b.joint("Head", Some(neck), neck_base + Vec3::Y * 0.05);
    b.capsule(neck_base - Vec3::Y * 0.03, neck_base + Vec3::Y * 0.06, 0.035, 0.03);
    let head_centre = neck_base + Vec3::Y * (0.05 + head);
    b.ellipsoid(head_centre, Vec3::new(head * 0.8, head, head * 0.9));
    b.joint("HeadTop_End", Some(head_joint), head_centre + Vec3::Y * head);
    let drop = arm_drop(b, pose);
    for pair in 0..arm_pairs {
        let suffix = if pair == 0 { String::new() } else { (pair + 1).to_string() };
        let height = b.position(chest).y - pair as f32 * torso * 0.28;
        let parent = if pair == 0 { chest } else { spine[spine.len().saturating_sub(1 + pair)] };
        let thickness = b.range(0.028, 0.04) * girth;
        let pair_drop = drop + pair as f32 * 0.45; // extra pairs hang lower, so the arms stay apart
        let direction = Vec3::new(pair_drop.cos(), -pair_drop.sin(), b.range(-0.1, 0.1));
        for (side, flip) in [("Left", false), ("Right", true)] {
            let place = |p: Vec3| if flip { mirror(p) } else { p };
            let shoulder = Vec3::new(0.04, height, 0.0);
            let points: Vec<Vec3> = [shoulder]
                .into_iter()
                .chain(along(
                    Vec3::new(shoulder_width, height, 0.0),
                    direction,
                    &[0.0, arm * 0.48, arm * 0.42, arm * 0.18],
                ))
                .map(place)
                .collect();
            let chain_names: Vec<String> = ["Shoulder", "Arm", "ForeArm", "Hand", "HandEnd"]
                .iter()
                .map(|n| format!("{side}{n}{suffix}"))
                .collect();
            let radii =
                [thickness * 1.2, thickness * 1.1, thickness * 0.9, thickness * 0.75, thickness * 0.5];
            b.chain(&chain_names, parent, &points, &radii, false);
        }
    }
    let toes = b.chance(0.6);
    for (side, flip) in [("Left", false), ("Right", true)] {
        let place = |p: Vec3| if flip { mirror(p) } else { p };
        let thigh = 0.06 * girth;
        let mut points = vec![
            Vec3::new(hip_width, leg, 0.0),
            Vec3::new(hip_width * 1.05, leg * 0.52, 0.012),
            Vec3::new(hip_width * 1.1, 0.05, -0.01),
        ];
        let mut chain_names: Vec<String> =
            ["UpLeg", "Leg", "Foot"].iter().map(|n| format!("{side}{n}")).collect();
        let mut radii = vec![thigh, thigh * 0.7, thigh * 0.5];
        if toes {
            points.extend([Vec3::new(hip_width * 1.1, 0.02, 0.08), Vec3::new(hip_width * 1.1, 0.02, 0.13)]);
            chain_names.extend([format!("{side}ToeBase"), format!("{side}Toe_End")]);
            radii.extend([thigh * 0.4, thigh * 0.3]);
        } else {
            points.push(Vec3::new(hip_width * 1.1, 0.02, 0.12));
            chain_names.push(format!("{side}Toe_End"));
            radii.push(thigh * 0.35);
        }
        let points: Vec<Vec3> = points.into_iter().map(place).collect();
        b.chain(&chain_names, hips, &points, &radii, false);
    }
    if tail {
        let segments = b.count(3, 6);
        let length = b.range(0.3, 0.6);
        let droop = b.range(0.2, 0.8);
        let points = along(
            Vec3::new(0.0, leg - 0.02, -0.08),
            Vec3::new(0.0, -droop, -1.0),
            &vec![length / segments as f32; segments],
        );
        let radii: Vec<f32> =
            (0..segments).map(|k| 0.04 * girth * (1.0 - k as f32 / segments as f32 * 0.8)).collect();
        b.chain(&names("Tail", segments), hips, &points, &radii, true);
    }
}

fn quadruped(b: &mut Builder, pose: Pose) {
    let height = b.range(0.35, 0.6);
    let length = b.range(0.6, 1.0);
    let girth = b.range(0.09, 0.16);
    let width = girth * b.range(0.7, 1.0);
    let hips = b.joint("Hips", None, Vec3::new(0.0, height, -length / 2.0));
    let spine_count = b.count(2, 4);
    let spine_points = along(b.position(hips), Vec3::Z, &vec![length / spine_count as f32; spine_count]);
    let spine = b.chain(&names("Spine", spine_count), hips, &spine_points, &vec![girth; spine_count], true);
    b.ellipsoid(Vec3::new(0.0, height, 0.0), Vec3::new(girth * 1.1, girth * 1.2, length * 0.5));
    let chest = *spine.last().expect("spine");
    let neck_count = b.count(1, 3);
    let raise = match pose {
        Pose::T => b.range(0.2, 0.5),
        Pose::A => b.range(0.6, 1.0),
        Pose::Relaxed => b.range(-0.2, 0.2),
    };
    let neck_length = b.range(0.15, 0.35);
    let neck_points = along(
        b.position(chest),
        Vec3::new(0.0, raise, 1.0),
        &vec![neck_length / neck_count as f32; neck_count],
    );
    let neck =
        b.chain(&names("Neck", neck_count), chest, &neck_points, &vec![girth * 0.55; neck_count], true);
    let head_size = b.range(0.07, 0.12);
    let head_base = b.position(*neck.last().expect("neck"));
    let head = b.joint("Head", Some(*neck.last().expect("neck")), head_base + Vec3::new(0.0, 0.02, 0.03));
    b.ellipsoid(
        head_base + Vec3::new(0.0, 0.0, head_size),
        Vec3::new(head_size * 0.7, head_size * 0.75, head_size * 1.3),
    );
    b.joint("Snout", Some(head), head_base + Vec3::new(0.0, -0.01, head_size * 2.2));
    for (front, parent, z) in
        [(true, chest, length / 2.0 - girth * 0.5), (false, hips, -length / 2.0 + girth * 0.5)]
    {
        let splay = match pose {
            Pose::T => 0.25,
            Pose::A => 0.12,
            Pose::Relaxed => 0.0,
        };
        for (side, flip) in [("Left", false), ("Right", true)] {
            let place = |p: Vec3| if flip { mirror(p) } else { p };
            let knee_bend = if front { 0.04 } else { -0.05 };
            let top = Vec3::new(width * 0.8, height - girth * 0.3, z);
            let foot = Vec3::new(width * 0.8 + splay * height, 0.03, z + 0.01);
            let points: Vec<Vec3> =
                [top, top.lerp(foot, 0.5) + Vec3::Z * knee_bend, foot, foot + Vec3::new(0.0, -0.01, 0.06)]
                    .into_iter()
                    .map(place)
                    .collect();
            let prefix = format!("{}{side}Leg", if front { "Front" } else { "Back" });
            let r = girth * 0.4;
            b.chain(&names(&prefix, 4), parent, &points, &[r, r * 0.75, r * 0.55, r * 0.45], false);
        }
    }
    let tail_count = b.count(2, 6);
    let tail_length = b.range(0.15, 0.5);
    let tail_points = along(
        b.position(hips),
        Vec3::new(0.0, b.range(-0.8, 0.3), -1.0),
        &vec![tail_length / tail_count as f32; tail_count],
    );
    let radii: Vec<f32> =
        (0..tail_count).map(|k| girth * 0.35 * (1.0 - 0.7 * k as f32 / tail_count as f32)).collect();
    b.chain(&names("Tail", tail_count), hips, &tail_points, &radii, true);
}

fn bird(b: &mut Builder, pose: Pose) {
    let size = b.range(0.12, 0.18);
    let leg = b.range(0.12, 0.3);
    let hips = b.joint("Hips", None, Vec3::new(0.0, leg, -size * 0.4));
    let chest = b.joint("Chest", Some(hips), Vec3::new(0.0, leg + size * 0.3, size * 0.5));
    b.ellipsoid(Vec3::new(0.0, leg + size * 0.2, 0.0), Vec3::new(size * 0.8, size * 0.85, size * 1.3));
    let neck_count = b.count(1, 3);
    let neck_length = b.range(0.06, 0.25);
    let neck_points = along(
        b.position(chest),
        Vec3::new(0.0, 1.0, 0.4),
        &vec![neck_length / neck_count as f32; neck_count],
    );
    let neck = b.chain(&names("Neck", neck_count), chest, &neck_points, &vec![size * 0.3; neck_count], true);
    let head_base = b.position(*neck.last().expect("neck"));
    let head = b.joint("Head", Some(*neck.last().expect("neck")), head_base + Vec3::Y * 0.02);
    b.ellipsoid(head_base + Vec3::new(0.0, 0.03, 0.02), Vec3::splat(size * 0.45));
    let beak = head_base + Vec3::new(0.0, 0.02, size * b.range(0.8, 1.6));
    b.capsule(head_base + Vec3::new(0.0, 0.03, size * 0.3), beak, size * 0.15, size * 0.03);
    b.joint("Beak", Some(head), beak);
    let span = b.range(0.5, 1.0);
    let (drop, sweep) = match pose {
        Pose::T => (b.range(-0.1, 0.1), 0.0),
        Pose::A => (b.range(0.3, 0.6), 0.3),
        Pose::Relaxed => (b.range(0.9, 1.2), 0.8),
    };
    for (side, flip) in [("L", false), ("R", true)] {
        let place = |p: Vec3| if flip { mirror(p) } else { p };
        let root = Vec3::new(size * 0.5, leg + size * 0.4, size * 0.3);
        let points: Vec<Vec3> = along(
            root,
            Vec3::new(drop.cos(), -drop.sin(), -sweep),
            &[0.0, span * 0.35, span * 0.35, span * 0.3],
        )
        .into_iter()
        .map(place)
        .collect();
        let ids = b.chain(
            &names(&format!("Wing{side}"), 4),
            chest,
            &points,
            &[size * 0.25, size * 0.2, size * 0.14, size * 0.08],
            false,
        );
        for pair in ids.windows(2) {
            // Flat feather sheet behind each wing bone.
            let (p, q) = (b.position(pair[0]), b.position(pair[1]));
            b.ellipsoid(
                (p + q) / 2.0 - Vec3::Z * size * 0.4,
                Vec3::new((q.x - p.x).abs() * 0.55 + 0.01, size * 0.06, size * 0.5),
            );
        }
        let foot = Vec3::new(size * 0.35, 0.02, size * 0.1);
        let leg_points: Vec<Vec3> = [
            Vec3::new(size * 0.35, leg, 0.0),
            Vec3::new(size * 0.35, leg * 0.5, -0.02),
            foot,
            foot + Vec3::Z * 0.06,
        ]
        .into_iter()
        .map(place)
        .collect();
        b.chain(
            &names(&format!("Leg{side}"), 4),
            hips,
            &leg_points,
            &[size * 0.2, size * 0.1, size * 0.08, size * 0.06],
            false,
        );
    }
    let tail_count = b.count(1, 3);
    let tail_points = along(b.position(hips), Vec3::new(0.0, 0.2, -1.0), &vec![size * 0.6; tail_count]);
    b.chain(&names("Tail", tail_count), hips, &tail_points, &vec![size * 0.2; tail_count], true);
}

fn fish(b: &mut Builder) {
    let length = b.range(0.7, 1.0);
    let depth = b.range(0.08, 0.2);
    let width = depth * b.range(0.4, 0.8);
    let root = b.joint("Root", None, Vec3::ZERO);
    let head = b.joint("Head", Some(root), Vec3::new(0.0, 0.0, length * 0.3));
    b.ellipsoid(Vec3::new(0.0, 0.0, length * 0.1), Vec3::new(width, depth, length * 0.32));
    b.joint("Jaw", Some(head), Vec3::new(0.0, -depth * 0.3, length * 0.45));
    let count = b.count(3, 7);
    let spine_points = along(Vec3::ZERO, -Vec3::Z, &vec![length * 0.55 / count as f32; count]);
    let radii: Vec<f32> = (0..count).map(|k| depth * 0.8 * (1.0 - 0.75 * k as f32 / count as f32)).collect();
    let spine = b.chain(&names("Spine", count), root, &spine_points, &radii, true);
    let tail_base = b.position(*spine.last().expect("spine"));
    let fin = b.joint("TailFin", Some(*spine.last().expect("spine")), tail_base - Vec3::Z * depth);
    let fin_height = depth * b.range(0.8, 1.3);
    b.ellipsoid(tail_base - Vec3::Z * depth * 0.8, Vec3::new(width * 0.15, fin_height, depth * 0.7));
    b.joint("TailFinEnd", Some(fin), tail_base - Vec3::Z * depth * 1.6);
    let dorsal = Vec3::new(0.0, depth * 1.1, 0.0);
    b.joint("DorsalFin", Some(root), dorsal);
    b.ellipsoid(dorsal - Vec3::Y * depth * 0.2, Vec3::new(width * 0.12, depth * 0.45, depth * 0.8));
    for (side, flip) in [("L", false), ("R", true)] {
        let p = Vec3::new(width * 0.9, -depth * 0.3, length * 0.15);
        let p = if flip { mirror(p) } else { p };
        b.joint(&format!("PectoralFin{side}"), Some(root), p);
        let tip = p + Vec3::new(if flip { -1.0 } else { 1.0 } * depth * 0.6, -depth * 0.2, -depth * 0.5);
        b.capsule(p, tip, depth * 0.12, depth * 0.05);
    }
}

fn snake(b: &mut Builder) {
    let worm = b.chance(0.35);
    let count = b.count(8, 16);
    let length = b.range(0.9, 1.0);
    let radius = if worm { b.range(0.04, 0.07) } else { b.range(0.025, 0.045) };
    let (amplitude, waves) =
        if worm { (b.range(0.0, 0.05), 1.0) } else { (b.range(0.05, 0.15), b.range(1.0, 2.5)) };
    let point = |k: usize| {
        let t = k as f32 / count as f32;
        Vec3::new(amplitude * (t * waves * std::f32::consts::TAU).sin(), radius, length * (0.5 - t))
    };
    let head = b.joint("Head", None, point(0) + Vec3::Z * radius * 1.5);
    b.ellipsoid(point(0) + Vec3::Z * radius, Vec3::new(radius * 1.3, radius * 1.0, radius * 2.0));
    let points: Vec<Vec3> = (0..count).map(point).collect();
    let radii: Vec<f32> = (0..count)
        .map(|k| radius * if worm { 1.0 } else { 1.0 - 0.8 * (k as f32 / count as f32).powi(2) })
        .collect();
    b.chain(&names("Body", count), head, &points, &radii, true);
}

fn insect(b: &mut Builder, pose: Pose) {
    let spider = b.chance(0.5);
    let pairs = if spider { 4 } else { 3 };
    let size = b.range(0.08, 0.12);
    let leg = b.range(0.25, 0.45);
    let lift = size + b.range(0.03, 0.1);
    let thorax = b.joint("Thorax", None, Vec3::new(0.0, lift, 0.0));
    b.ellipsoid(Vec3::new(0.0, lift, 0.0), Vec3::new(size, size * 0.7, size * 1.1));
    let abdomen = b.joint("Abdomen", Some(thorax), Vec3::new(0.0, lift + size * 0.2, -size * 1.2));
    let abdomen_size = size * b.range(1.2, 1.8);
    b.ellipsoid(
        Vec3::new(0.0, lift + size * 0.2, -size * 1.1 - abdomen_size),
        Vec3::new(abdomen_size * 0.8, abdomen_size * 0.7, abdomen_size),
    );
    b.joint("AbdomenEnd", Some(abdomen), Vec3::new(0.0, lift + size * 0.2, -size * 1.1 - abdomen_size * 2.0));
    let head = b.joint("Head", Some(thorax), Vec3::new(0.0, lift + size * 0.1, size * 1.1));
    b.ellipsoid(Vec3::new(0.0, lift + size * 0.1, size * 1.5), Vec3::splat(size * 0.55));
    if !spider {
        for (side, flip) in [("L", false), ("R", true)] {
            let base = Vec3::new(size * 0.25, lift + size * 0.5, size * 1.8);
            let tip = base + Vec3::new(size * 0.8, size * 1.2, size * 1.5);
            let (base, tip) = if flip { (mirror(base), mirror(tip)) } else { (base, tip) };
            b.chain(
                &[format!("Antenna{side}1"), format!("Antenna{side}2")],
                head,
                &[base, tip],
                &[size * 0.06, size * 0.04],
                false,
            );
        }
    }
    let knee_height = match pose {
        Pose::T => 0.25,
        Pose::A => 0.45,
        Pose::Relaxed => 0.65,
    };
    for k in 0..pairs {
        let z = size * (0.8 - 1.6 * k as f32 / (pairs - 1) as f32);
        let angle = (0.9 - 1.8 * k as f32 / (pairs - 1) as f32) * b.range(0.8, 1.1);
        for (side, flip) in [("L", false), ("R", true)] {
            let outward = Vec3::new(angle.cos(), 0.0, angle.sin());
            let hip = Vec3::new(size * 0.8 * outward.x, lift, z);
            let knee = hip + outward * leg * 0.45 + Vec3::Y * leg * knee_height;
            let foot = hip + outward * leg;
            let foot = Vec3::new(foot.x, 0.01, foot.z);
            let points: Vec<Vec3> =
                [hip, knee, foot].into_iter().map(|p| if flip { mirror(p) } else { p }).collect();
            let r = size * 0.28; // thick enough to survive the 64-cell grid at full leg span
            b.chain(
                &names(&format!("Leg{side}{}_", k + 1), 3),
                thorax,
                &points,
                &[r, r * 0.8, r * 0.5],
                false,
            );
        }
    }
}

fn tentacled(b: &mut Builder, pose: Pose) {
    let count = b.count(4, 8);
    let segments = b.count(3, 6);
    let size = b.range(0.15, 0.25);
    let length = b.range(0.5, 0.9);
    let lift = length * 0.6;
    let mantle = b.joint("Mantle", None, Vec3::new(0.0, lift, 0.0));
    let mantle_height = size * b.range(1.2, 1.8);
    b.ellipsoid(Vec3::new(0.0, lift + size * 0.6, 0.0), Vec3::new(size, mantle_height, size));
    b.joint("MantleTop", Some(mantle), Vec3::new(0.0, lift + size * 2.0, 0.0));
    let spread = match pose {
        Pose::T => 1.2,
        Pose::A => 0.8,
        Pose::Relaxed => 0.4,
    };
    for t in 0..count {
        let angle = std::f32::consts::TAU * t as f32 / count as f32 + b.range(-0.2, 0.2);
        let out = Vec3::new(angle.sin(), 0.0, angle.cos());
        let curl = b.range(-0.4, 0.4);
        let mut at = Vec3::new(0.0, lift, 0.0) + out * size * 0.6;
        let mut points = Vec::with_capacity(segments);
        let step = length / segments as f32;
        for s in 0..segments {
            let bend = spread * (1.0 - s as f32 / segments as f32) + curl * s as f32 / segments as f32;
            at += (out * bend.sin() - Vec3::Y * bend.cos()).normalize() * step;
            points.push(Vec3::new(at.x, at.y.max(0.01), at.z));
        }
        let radii: Vec<f32> =
            (0..segments).map(|s| size * 0.22 * (1.0 - 0.8 * s as f32 / segments as f32)).collect();
        b.chain(&names(&format!("Tentacle{}_", t + 1), segments), mantle, &points, &radii, true);
    }
}

fn machine(b: &mut Builder, pose: Pose) {
    let width = b.range(0.25, 0.4);
    let base_height = b.range(0.08, 0.15);
    let wheel = b.range(0.05, 0.09);
    let lift = wheel + base_height * 0.5;
    let base = b.joint("Base", None, Vec3::new(0.0, lift, 0.0));
    b.ellipsoid(Vec3::new(0.0, lift, 0.0), Vec3::new(width * 0.6, base_height * 0.6, width * 0.75));
    for (name, x, z) in [
        ("FrontLeftWheel", 1.0, 1.0),
        ("FrontRightWheel", -1.0, 1.0),
        ("BackLeftWheel", 1.0, -1.0),
        ("BackRightWheel", -1.0, -1.0),
    ] {
        let hub = Vec3::new(x * width * 0.6, wheel, z * width * 0.5);
        b.joint(name, Some(base), hub);
        b.capsule(hub - Vec3::X * wheel * 0.3, hub + Vec3::X * wheel * 0.3, wheel, wheel);
    }
    let links = b.count(2, 4);
    let reach = b.range(0.5, 0.8);
    let tilt = match pose {
        Pose::T => 0.0,
        Pose::A => 0.5,
        Pose::Relaxed => 1.0,
    };
    let turret = Vec3::new(0.0, lift + base_height * 0.6, 0.0);
    let mut points = vec![turret];
    let mut direction = Vec3::Y;
    let mut at = turret;
    for k in 0..links {
        if k > 0 {
            direction = Vec3::new(0.0, direction.y * 0.6 - tilt * 0.3, direction.z + 0.5).normalize();
        }
        at += direction * reach / links as f32;
        points.push(at);
    }
    let thickness = b.range(0.025, 0.045);
    let mut arm_names = vec!["ArmBase".to_string()];
    arm_names.extend(names("Arm", links));
    let radii: Vec<f32> = (0..=links).map(|k| thickness * (1.3 - 0.5 * k as f32 / links as f32)).collect();
    let arm = b.chain(&arm_names, base, &points, &radii, false);
    let wrist = *arm.last().expect("arm");
    let end = b.position(wrist);
    for (name, x) in [("GripperLeft", 1.0), ("GripperRight", -1.0)] {
        let tip = end + Vec3::new(x * thickness * 1.5, -thickness, thickness * 3.0);
        b.chain(&[name.to_string()], wrist, &[tip], &[thickness * 0.4], true);
    }
}
