//! Joint labels without a learned model: the engine-side clean-up of raw joint names (Rigel3D §9, "Engine-side
//! cleanup without an LLM", rules 1-6: [`clean_label`]) and renaming a skeleton's joints to a fixed
//! vocabulary ([`relabel`]) by a rule-based matcher and a one-to-one assignment.
//!
//! This is the rule-based labeler. The learned open-vocabulary labeler of Rigel3D §8 (joint features matched
//! to MiniLM text embeddings, trained with InfoNCE) is not built yet; when it is, its joint-to-name scores
//! replace [`canonical_candidates`] and the assignment below stays.
//!
//! Matching works on the cleaned PascalCase name's tokens: the side (`Left`/`Right` prefix), the body-part
//! words (`Upper`+`Arm`, `Thigh`, `Calf`, ...) looked up in `FAMILIES`, and an order key (the number,
//! `Proximal`/`Intermediate`/`Distal`). Chains of one family (the spine, the neck, each finger) take their
//! canonical joints by rank within the skeleton, so `spine_01..03`, `Spine, Spine1, Spine2` and
//! `spine, spine1, chest` all become `Spine, Chest, UpperChest`. The assignment of joints to the chosen
//! vocabulary's names maximises the summed match scores ([`hungarian`]); joints left without a name keep their
//! cleaned one, made unique.

use super::assignment::hungarian;
use super::vocab::Vocabulary;
use crate::asset::Skeleton;
use std::collections::{BTreeMap, HashSet};

/// A cleaned joint label (§9): PascalCase with a `Left`/`Right` prefix when the raw name carried a side.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CleanedLabel {
    pub name: String,
    /// False for strictly generic names (`Joint1`, `Bone.001`, `Obj_42`: §9 rule 6).
    pub informative: bool,
}

/// Prefixes of rule 2 that end in a fixed separator, compared without case.
const PREFIXES: [&str; 6] = ["bind_", "jnt_", "bn_", "def-", "org-", "pasted__"];

/// Rule 5's dictionary: non-English anatomical (and side) words, compared without case, and their English.
/// Kept small on purpose; words not listed stay as they are (§9 rule 3: "if unsure, keep the original").
///
/// | word | English | word | English | word | English |
/// |---|---|---|---|---|---|
/// | cuisse, muslo, oberschenkel | Thigh | brazo, bras | Arm | antebrazo, avantbras, unterarm | Forearm |
/// | pierna, jambe, bein | Leg | cabeza, tete, kopf | Head | cuello, cou, hals | Neck |
/// | mano | Hand | pie, pied, fuss | Foot | hombro, epaule, schulter | Shoulder |
/// | codo, coude, ellbogen | Elbow | rodilla, genou, knie | Knee | dedo, doigt | Finger |
/// | pulgar, pouce, daumen | Thumb | cola, queue | Tail | columna, wirbelsaeule | Spine |
/// | cadera, hanche | Hip | becken | Pelvis | oberarm | UpperArm |
/// | izquierdo, izquierda, gauche, links | Left | derecho, derecha, droite, rechts | Right | | |
const DICTIONARY: &[(&str, &str)] = &[
    ("cuisse", "Thigh"),
    ("muslo", "Thigh"),
    ("oberschenkel", "Thigh"),
    ("brazo", "Arm"),
    ("bras", "Arm"),
    ("antebrazo", "Forearm"),
    ("avantbras", "Forearm"),
    ("unterarm", "Forearm"),
    ("pierna", "Leg"),
    ("jambe", "Leg"),
    ("bein", "Leg"),
    ("cabeza", "Head"),
    ("tete", "Head"),
    ("kopf", "Head"),
    ("cuello", "Neck"),
    ("cou", "Neck"),
    ("hals", "Neck"),
    ("mano", "Hand"),
    ("pie", "Foot"),
    ("pied", "Foot"),
    ("fuss", "Foot"),
    ("hombro", "Shoulder"),
    ("epaule", "Shoulder"),
    ("schulter", "Shoulder"),
    ("codo", "Elbow"),
    ("coude", "Elbow"),
    ("ellbogen", "Elbow"),
    ("rodilla", "Knee"),
    ("genou", "Knee"),
    ("knie", "Knee"),
    ("dedo", "Finger"),
    ("doigt", "Finger"),
    ("pulgar", "Thumb"),
    ("pouce", "Thumb"),
    ("daumen", "Thumb"),
    ("cola", "Tail"),
    ("queue", "Tail"),
    ("columna", "Spine"),
    ("wirbelsaeule", "Spine"),
    ("cadera", "Hip"),
    ("hanche", "Hip"),
    ("becken", "Pelvis"),
    ("oberarm", "UpperArm"),
    ("izquierdo", "Left"),
    ("izquierda", "Left"),
    ("gauche", "Left"),
    ("links", "Left"),
    ("derecho", "Right"),
    ("derecha", "Right"),
    ("droite", "Right"),
    ("rechts", "Right"),
];

/// Cleans one raw joint label by §9's engine-side rules:
/// 1. drop everything up to the last `--`, then up to the last `:`;
/// 2. strip known prefixes (`mixamorig\d*`, `Bip\d+_`, `Bind_`, `jnt_`, `bn_`, `DEF-`, `ORG-`, Maya's
///    `pasted__`; also the armature's own name where the bone repeats it, with one short capitals tag after
///    it: `SK_Female_Rig_V1_MainC--SK_Female_Rig_V1_SH_lShoulderJ`) and suffixes (`_Skeleton_\d+`, `_end`,
///    a trailing `J`);
/// 3. detect the side (`.L/.R`, `_L_/_R_`, `Left/Right`, `l`/`r` before a capital) and emit it as a prefix;
/// 4. PascalCase, digits kept; 5. translate through the table `DICTIONARY` (in this file);
/// 6. flag names matching `^(joint|bone|obj|node)[._]?\d+$` (after rules 1-2) as uninformative.
///
/// A label that would clean to nothing keeps the name rule 1 left.
pub fn clean_label(raw: &str) -> CleanedLabel {
    let (armature, bone) = match raw.rfind("--") {
        Some(at) => (&raw[..at], &raw[at + 2..]),
        None => ("", raw),
    };
    let bone = bone.rsplit(':').next().unwrap_or(bone);
    let stripped = strip_prefixes(strip_armature_stem(armature, bone));
    let informative = !is_generic(stripped);
    let mut tokens: Vec<String> = split_tokens(stripped).into_iter().map(translate).collect();
    strip_suffixes(&mut tokens);
    let side = take_side(&mut tokens);
    let mut name = side.map_or(String::new(), |s| s.prefix().to_string());
    for token in &tokens {
        name.push_str(&pascal(token));
    }
    if tokens.is_empty() {
        name = bone.to_string();
    }
    CleanedLabel { name, informative }
}

/// Removes the armature's leading `_`-separated pieces where the bone repeats them, plus one tag of two or
/// three capitals that follows them (`SH_`), as long as something is left.
fn strip_armature_stem<'a>(armature: &str, bone: &'a str) -> &'a str {
    let shared = armature.split('_').zip(bone.split('_')).take_while(|(a, b)| a == b).count();
    let pieces: Vec<&str> = bone.split('_').collect();
    if shared == 0 || shared >= pieces.len() {
        return bone;
    }
    let mut start: usize = pieces[..shared].iter().map(|p| p.len() + 1).sum();
    let tag = pieces[shared];
    if shared + 1 < pieces.len()
        && (2..=3).contains(&tag.len())
        && tag.bytes().all(|b| b.is_ascii_uppercase())
    {
        start += tag.len() + 1;
    }
    &bone[start..]
}

/// Rule 2's prefixes, repeatedly, while something is left.
fn strip_prefixes(mut name: &str) -> &str {
    loop {
        let lower = name.to_ascii_lowercase();
        let cut = PREFIXES
            .iter()
            .find(|p| lower.starts_with(*p))
            .map(|p| p.len())
            .or_else(|| word_digits_prefix(&lower, "mixamorig", true, &[':', '_']))
            .or_else(|| word_digits_prefix(&lower, "bip", false, &['_', ' ']));
        match cut {
            Some(cut) if cut < name.len() => name = &name[cut..],
            _ => return name,
        }
    }
}

/// Length of `word`, then digits (optional or at least one), then one of `ends` at the start of `lower`.
fn word_digits_prefix(lower: &str, word: &str, digits_optional: bool, ends: &[char]) -> Option<usize> {
    let rest = lower.strip_prefix(word)?;
    let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
    let end = rest[digits..].chars().next()?;
    ((digits_optional || digits > 0) && ends.contains(&end)).then_some(word.len() + digits + 1)
}

/// Rule 6: `^(joint|bone|obj|node)[._]?\d+$`, without case.
fn is_generic(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    ["joint", "bone", "obj", "node"].iter().any(|word| {
        lower.strip_prefix(word).is_some_and(|rest| {
            let digits = rest.strip_prefix(['.', '_']).unwrap_or(rest);
            !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())
        })
    })
}

/// Splits a name into word and number tokens: at every character that is not a letter or digit, between a
/// lower-case letter and a capital (`lShoulder`), before the last capital of a run that goes on in lower
/// case (`FrontRLeg` -> `Front`, `R`, `Leg`), and between letters and digits.
fn split_tokens(name: &str) -> Vec<String> {
    let chars: Vec<char> = name.chars().collect();
    let mut tokens = Vec::new();
    let mut current = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            tokens.extend((!current.is_empty()).then(|| std::mem::take(&mut current)));
            continue;
        }
        if let Some(p) = current.chars().last() {
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            if (p.is_lowercase() && c.is_uppercase())
                || (p.is_ascii_digit() != c.is_ascii_digit())
                || (p.is_uppercase() && c.is_uppercase() && next_lower)
            {
                tokens.push(std::mem::take(&mut current));
            }
        }
        current.push(c);
    }
    tokens.extend((!current.is_empty()).then_some(current));
    tokens
}

fn translate(token: String) -> String {
    let lower = token.to_lowercase();
    DICTIONARY.iter().find(|(word, _)| *word == lower).map_or(token, |(_, english)| english.to_string())
}

/// Rule 2's suffixes: `Skeleton` + number, `end`, a trailing capital `J`; never the last token.
fn strip_suffixes(tokens: &mut Vec<String>) {
    loop {
        let n = tokens.len();
        if n > 2 && tokens[n - 2].eq_ignore_ascii_case("skeleton") && is_number(&tokens[n - 1]) {
            tokens.truncate(n - 2);
        } else if n > 1 && (tokens[n - 1].eq_ignore_ascii_case("end") || tokens[n - 1] == "J") {
            tokens.pop();
        } else {
            return;
        }
    }
}

fn is_number(token: &str) -> bool {
    !token.is_empty() && token.bytes().all(|b| b.is_ascii_digit())
}

/// A side of the body.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Side {
    Left,
    Right,
}

impl Side {
    fn prefix(self) -> &'static str {
        match self {
            Side::Left => "Left",
            Side::Right => "Right",
        }
    }
}

/// Rule 3: the first side token (`L`, `R`, `l`, `r`, `Left`, `Right` in any case) is removed and returned.
/// A lone token is a name, not a side.
fn take_side(tokens: &mut Vec<String>) -> Option<Side> {
    if tokens.len() < 2 {
        return None;
    }
    let (at, side) = tokens.iter().enumerate().find_map(|(i, t)| match t.to_ascii_lowercase().as_str() {
        "l" | "left" => Some((i, Side::Left)),
        "r" | "right" => Some((i, Side::Right)),
        _ => None,
    })?;
    tokens.remove(at);
    Some(side)
}

/// Rule 4: a capital first letter; runs of capitals longer than two (`HEAD`) go to lower case after it.
fn pascal(token: &str) -> String {
    let mut chars = token.chars();
    let Some(first) = chars.next() else { return String::new() };
    let rest: String = chars.collect();
    let shout = token.chars().count() > 2 && token.chars().all(|c| !c.is_lowercase());
    let rest = if shout { rest.to_lowercase() } else { rest };
    first.to_uppercase().chain(rest.chars()).collect()
}

/// A family of canonical joints: aliases (the body-part words joined in lower case, a score, an order within
/// the chain), whether it has sides, and its canonical joints (side prefix added) by rank in the skeleton.
struct Family {
    aliases: &'static [(&'static str, f64, u8)],
    sided: bool,
    canonical: &'static [&'static str],
}

/// The families the matcher knows: the crosswalk's canonical joints (`super::vocab::CROSSWALK`). Weaker
/// aliases (`knee`, `elbow`: the joint at the end of the bone, or an IK target) score lower than a
/// bone's own name, so the one-to-one assignment prefers `leg_L` to `knee_L` for the shin.
const FAMILIES: &[Family] = &[
    Family { aliases: &[("root", 1.0, 0)], sided: false, canonical: &["Root"] },
    Family {
        aliases: &[("pelvis", 1.0, 0), ("hips", 1.0, 0), ("hip", 0.9, 0)],
        sided: false,
        canonical: &["Pelvis"],
    },
    Family {
        aliases: &[("spine", 1.0, 0), ("chest", 1.0, 1), ("upperchest", 1.0, 2)],
        sided: false,
        canonical: &["Spine", "Chest", "UpperChest"],
    },
    Family { aliases: &[("neck", 1.0, 0)], sided: false, canonical: &["Neck"] },
    Family { aliases: &[("head", 1.0, 0)], sided: false, canonical: &["Head"] },
    Family { aliases: &[("jaw", 1.0, 0)], sided: false, canonical: &["Jaw"] },
    Family { aliases: &[("eye", 1.0, 0)], sided: true, canonical: &["Eye"] },
    Family {
        aliases: &[("clavicle", 1.0, 0), ("shoulder", 1.0, 0), ("collar", 1.0, 0)],
        sided: true,
        canonical: &["Clavicle"],
    },
    Family {
        aliases: &[("upperarm", 1.0, 0), ("arm", 1.0, 0), ("uparm", 1.0, 0), ("humerus", 0.9, 0)],
        sided: true,
        canonical: &["UpperArm"],
    },
    Family {
        aliases: &[
            ("forearm", 1.0, 0),
            ("lowerarm", 1.0, 0),
            ("loarm", 1.0, 0),
            ("ulna", 0.9, 0),
            ("elbow", 0.8, 0),
        ],
        sided: true,
        canonical: &["Forearm"],
    },
    Family { aliases: &[("hand", 1.0, 0), ("wrist", 0.8, 0)], sided: true, canonical: &["Hand"] },
    Family {
        aliases: &[
            ("thigh", 1.0, 0),
            ("upleg", 1.0, 0),
            ("upperleg", 1.0, 0),
            ("femur", 0.9, 0),
            ("hip", 0.8, 0),
        ],
        sided: true,
        canonical: &["Thigh"],
    },
    Family {
        aliases: &[
            ("shin", 1.0, 0),
            ("calf", 1.0, 0),
            ("leg", 1.0, 0),
            ("lowerleg", 1.0, 0),
            ("loleg", 1.0, 0),
            ("knee", 0.8, 0),
        ],
        sided: true,
        canonical: &["Shin"],
    },
    Family { aliases: &[("foot", 1.0, 0), ("ankle", 0.8, 0)], sided: true, canonical: &["Foot"] },
    Family {
        aliases: &[("toebase", 1.0, 0), ("toes", 1.0, 0), ("toe", 1.0, 0), ("ball", 1.0, 0)],
        sided: true,
        canonical: &["Toes"],
    },
    Family {
        aliases: &[("thumb", 1.0, 0), ("handthumb", 1.0, 0)],
        sided: true,
        canonical: &["Thumb1", "Thumb2", "Thumb3"],
    },
    Family {
        aliases: &[("index", 1.0, 0), ("handindex", 1.0, 0)],
        sided: true,
        canonical: &["Index1", "Index2", "Index3"],
    },
    Family {
        aliases: &[("middle", 1.0, 0), ("handmiddle", 1.0, 0)],
        sided: true,
        canonical: &["Middle1", "Middle2", "Middle3"],
    },
    Family {
        aliases: &[("ring", 1.0, 0), ("handring", 1.0, 0)],
        sided: true,
        canonical: &["Ring1", "Ring2", "Ring3"],
    },
    Family {
        aliases: &[("little", 1.0, 0), ("pinky", 1.0, 0), ("handpinky", 1.0, 0), ("handlittle", 1.0, 0)],
        sided: true,
        canonical: &["Little1", "Little2", "Little3"],
    },
];

/// Words that make a name containing an alias something else (`ik_foot`, `front_leg`, `shield_arm`):
/// a match with extra words is kept only when none of them is one of these.
const VETO: &[&str] = &[
    "target",
    "pole",
    "ik",
    "twist",
    "tip",
    "end",
    "helper",
    "front",
    "back",
    "rear",
    "hind",
    "weapon",
    "shield",
    "sheath",
    "quiver",
    "guard",
    "cape",
    "ear",
    "tail",
    "trunk",
    "fin",
    "wing",
    "metacarpal",
];

/// Score of a match that needs extra words around the alias (`Bovidae_Head`), relative to an exact one.
const PARTIAL: f64 = 0.5;

/// The phalanx words, in chain order: they order a finger's joints like numbers do.
const PHALANGES: [&str; 4] = ["metacarpal", "proximal", "intermediate", "distal"];

/// One possible canonical joint for a joint, before chains are ranked.
struct Candidate {
    family: usize,
    side: Option<Side>,
    score: f64,
    order: ChainOrder,
}

/// Order within a family's chain: alias order (`spine` < `chest`), then the number (-1 for none), then the
/// phalanx.
type ChainOrder = (u8, i64, usize);

/// (family, side) -> (score, order, joint) of every joint matching that family on that side.
type Chains = BTreeMap<(usize, Option<Side>), Vec<(f64, ChainOrder, usize)>>;

/// The matcher's view of a cleaned name: side, body-part words (lower case), order key.
fn candidates(cleaned: &str) -> Vec<Candidate> {
    let mut tokens = split_tokens(cleaned);
    let side = match tokens.first().map(String::as_str) {
        Some("Left") if tokens.len() > 1 => Some(Side::Left),
        Some("Right") if tokens.len() > 1 => Some(Side::Right),
        _ => None,
    };
    if side.is_some() {
        tokens.remove(0);
    }
    let number = tokens.iter().find(|t| is_number(t)).and_then(|t| t.parse::<i64>().ok()).unwrap_or(-1);
    let lower: Vec<String> = tokens.iter().filter(|t| !is_number(t)).map(|t| t.to_lowercase()).collect();
    let phalanx = lower.iter().find_map(|t| PHALANGES.iter().position(|p| *p == t.as_str()));
    // A non-thumb metacarpal has no canonical joint; for the other words the phalanx is an order key.
    let words: Vec<&str> = lower.iter().map(String::as_str).filter(|t| !PHALANGES[1..].contains(t)).collect();
    let mut found = Vec::new();
    for (family, spec) in FAMILIES.iter().enumerate() {
        if spec.sided != side.is_some() {
            continue;
        }
        let best = spec
            .aliases
            .iter()
            .filter_map(|&(alias, score, order)| {
                let factor = alias_match(&words, alias, family_is_thumb(family))?;
                Some((score * factor, order))
            })
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((score, order)) = best {
            found.push(Candidate { family, side, score, order: (order, number, phalanx.unwrap_or(0)) });
        }
    }
    found
}

fn family_is_thumb(family: usize) -> bool {
    FAMILIES[family].canonical[0] == "Thumb1"
}

/// 1 when the words are exactly the alias, [`PARTIAL`] when a contiguous run of them is and the rest has no
/// [`VETO`] word, else no match. A thumb's metacarpal is the thumb's first joint (VRM), so only there the
/// word `metacarpal` is allowed.
fn alias_match(words: &[&str], alias: &str, thumb: bool) -> Option<f64> {
    let words: Vec<&str> = words.iter().copied().filter(|w| !(thumb && *w == "metacarpal")).collect();
    for start in 0..words.len() {
        let mut joined = String::new();
        for (end, word) in words.iter().enumerate().skip(start) {
            joined.push_str(word);
            if joined.len() > alias.len() {
                break;
            }
            if joined == alias {
                let rest = words[..start].iter().chain(&words[end + 1..]);
                let extra = words.len() - (end + 1 - start);
                return match extra {
                    0 => Some(1.0),
                    _ if rest.clone().any(|w| VETO.contains(w)) => None,
                    _ => Some(PARTIAL),
                };
            }
        }
    }
    None
}

/// Canonical joints (crosswalk role names) each joint may take, with scores: every family match, chains
/// resolved by rank among the skeleton's joints matching that family on that side. Deterministic: ties in
/// the order key go to the lower joint index.
pub fn canonical_candidates(cleaned: &[String]) -> Vec<Vec<(String, f64)>> {
    let mut chains = Chains::new();
    for (joint, name) in cleaned.iter().enumerate() {
        for c in candidates(name) {
            chains.entry((c.family, c.side)).or_default().push((c.score, c.order, joint));
        }
    }
    let mut result = vec![Vec::new(); cleaned.len()];
    for ((family, side), mut members) in chains {
        // Exact matches rank before partial ones, then by chain order.
        members.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        for (rank, (score, _, joint)) in members.into_iter().enumerate() {
            if let Some(canonical) = FAMILIES[family].canonical.get(rank) {
                let prefix = side.map_or("", Side::prefix);
                result[joint].push((format!("{prefix}{canonical}"), score));
            }
        }
    }
    result
}

/// What [`relabel`] did to one joint.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct JointLabel {
    pub raw: String,
    pub cleaned: String,
    pub informative: bool,
    /// The canonical joint it was assigned (`LeftUpperArm`), `None` when unmatched.
    pub canonical: Option<String>,
    /// Its new name: the vocabulary's name, or for unmatched joints the cleaned name made unique.
    pub name: String,
}

impl JointLabel {
    pub fn matched(&self) -> bool {
        self.canonical.is_some()
    }
}

/// New names for every joint of `skeleton` in `vocabulary`, in joint order: a one-to-one assignment of
/// joints to the vocabulary's names maximising the summed match scores; joints with no match keep their
/// cleaned name (`Joint{index}` when that is empty), with `_2`, `_3`, ... added where it would repeat a name.
pub fn relabel(skeleton: &Skeleton, vocabulary: Vocabulary) -> Vec<JointLabel> {
    let cleaned: Vec<CleanedLabel> = skeleton.joints.iter().map(|j| clean_label(&j.name)).collect();
    let names: Vec<String> = cleaned.iter().map(|c| c.name.clone()).collect();
    let targets = vocabulary.names();
    let rows = skeleton.joints.len();
    let cols = targets.len();
    let mut cost = vec![0.0; rows * cols];
    let mut canonical_of = vec![None; rows * cols];
    for (joint, options) in canonical_candidates(&names).into_iter().enumerate() {
        for (canonical, score) in options {
            let Some(name) = vocabulary.name_of(&canonical) else { continue };
            let col = targets.iter().position(|t| *t == name).expect("crosswalk names are in the vocabulary");
            // Several roles never share a name, so a joint's best score per column wins.
            if -score < cost[joint * cols + col] {
                cost[joint * cols + col] = -score;
                canonical_of[joint * cols + col] = Some(canonical);
            }
        }
    }
    let assigned = hungarian(&cost, rows, cols);
    let mut labels: Vec<JointLabel> = Vec::with_capacity(rows);
    let mut taken: HashSet<String> = HashSet::new();
    for (joint, col) in assigned.iter().enumerate() {
        let canonical = col.and_then(|c| canonical_of[joint * cols + c].clone());
        if canonical.is_some() {
            taken.insert(targets[col.expect("a canonical joint comes with its column")].to_string());
        }
        labels.push(JointLabel {
            raw: skeleton.joints[joint].name.clone(),
            cleaned: cleaned[joint].name.clone(),
            informative: cleaned[joint].informative,
            canonical,
            name: String::new(),
        });
    }
    for (joint, label) in labels.iter_mut().enumerate() {
        label.name = match (&label.canonical, assigned[joint]) {
            (Some(_), Some(col)) => targets[col].to_string(),
            _ => {
                let base =
                    if label.cleaned.is_empty() { format!("Joint{joint}") } else { label.cleaned.clone() };
                let mut name = base.clone();
                let mut k = 2;
                while taken.contains(&name) {
                    name = format!("{base}_{k}");
                    k += 1;
                }
                taken.insert(name.clone());
                name
            }
        };
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asset::Joint;
    use glam::Vec3;
    use proptest::prelude::*;

    fn cleaned(raw: &str) -> String {
        clean_label(raw).name
    }

    #[test]
    fn cleans_the_papers_examples() {
        for (raw, expected) in [
            ("metarig--spine.1", "Spine1"),
            ("Armature--mixamorig:LeftForeArm", "LeftForeArm"),
            ("Armature--Mutant:LeftToeBase", "LeftToeBase"),
            ("GLTF_created_0--shoulder.R_Skeleton_14", "RightShoulder"),
            ("Bip001--Bip001_L_UpperArm", "LeftUpperArm"),
            ("group--pasted__Neck", "Neck"),
            ("SK_Female_Rig_V1_MainC--SK_Female_Rig_V1_SH_lShoulderJ", "LeftShoulder"),
            // The prompt's examples and the rule texts.
            ("mixamorig:LeftBrazo", "LeftArm"),
            ("Armature:Cuisse_01", "Thigh01"),
            ("lower_arm_L", "LeftLowerArm"),
            ("Arm_L_003", "LeftArm003"),
            ("mixamorig5:Hips", "Hips"),
            ("DEF-upper_arm.L", "LeftUpperArm"),
            ("ORG-spine.003", "Spine003"),
            ("jnt_Bind_hand_r", "RightHand"),
            ("bn_head_end", "Head"),
            ("Bip01 R Calf", "RightCalf"),
        ] {
            assert_eq!(cleaned(raw), expected, "{raw}");
        }
    }

    /// A sample of the shared data's naming schemes (`../shared/data/rigged/`: 0 A.D. bipeds, quadrupeds,
    /// birds and fish; MPFB's Unreal-style names), as `rigel inspect --json` lists them.
    #[test]
    fn cleans_the_shared_datas_naming_schemes() {
        for (raw, expected) in [
            // MPFB game_engine rig.
            ("thigh_l", "LeftThigh"),
            ("spine_01", "Spine01"),
            ("neck_01", "Neck01"),
            ("upperarm_r", "RightUpperarm"),
            ("index_03_l", "LeftIndex03"),
            ("ball_r", "RightBall"),
            ("Root", "Root"),
            // 0 A.D. bipeds.
            ("shoulder_L", "LeftShoulder"),
            ("forearm_R", "RightForearm"),
            ("fingertip_L", "LeftFingertip"),
            ("sheath_02_R", "RightSheath02"),
            ("weapon_bow", "WeaponBow"),
            // 0 A.D. animals.
            ("FrontLeg1_L", "LeftFrontLeg1"),
            ("Bovidae_RearFoot_right", "RightBovidaeRearFoot"),
            ("Bovidae_TailTip", "BovidaeTailTip"),
            ("l_upperarm", "LeftUpperarm"),
            ("r_hoof_back", "RightHoofBack"),
            ("FrontRKnee", "RightFrontKnee"),
            ("BackLLeg", "LeftBackLeg"),
            ("Elephantidae_Trunk_11", "ElephantidaeTrunk11"),
            ("Fox_Tail4.001", "FoxTail4001"),
            ("right_leg-target", "RightLegTarget"),
            ("tailFeather_Left45", "LeftTailFeather45"),
            ("Hippopotamidae_Lower_Spine_2_R", "RightHippopotamidaeLowerSpine2"),
            ("tuna_fin_02_right", "RightTunaFin02"),
            ("BottomJaw_helper", "BottomJawHelper"),
            ("End", "End"),
        ] {
            assert_eq!(cleaned(raw), expected, "{raw}");
        }
    }

    #[test]
    fn generic_names_are_uninformative() {
        for raw in
            ["Joint1", "Bone.001", "Obj_42", "node7", "Bone_012", "Armature--joint_3", "mixamorig:Bone.002"]
        {
            assert!(!clean_label(raw).informative, "{raw}");
        }
        for raw in ["Arm_L_003", "Bone", "BoneTail1", "Tail2_001", "spine_01", "Jointed1"] {
            assert!(clean_label(raw).informative, "{raw}");
        }
    }

    fn chain(names: &[&str]) -> Skeleton {
        let joints = names
            .iter()
            .enumerate()
            .map(|(i, name)| Joint {
                name: name.to_string(),
                parent: i.checked_sub(1),
                rest_position: Vec3::new(0.0, i as f32, 0.0),
                rest_rotation: None,
                tail: None,
            })
            .collect();
        Skeleton { joints }
    }

    fn renamed(names: &[&str], vocabulary: Vocabulary) -> Vec<String> {
        relabel(&chain(names), vocabulary).into_iter().map(|l| l.name).collect()
    }

    #[test]
    fn renames_between_naming_schemes() {
        let ue = ["pelvis", "spine_01", "spine_02", "spine_03", "thigh_l", "calf_l", "ball_l", "index_01_r"];
        assert_eq!(
            renamed(&ue, Vocabulary::Mixamo),
            ["Hips", "Spine", "Spine1", "Spine2", "LeftUpLeg", "LeftLeg", "LeftToeBase", "RightHandIndex1"]
        );
        let mixamo = ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:LeftArm"];
        assert_eq!(renamed(&mixamo, Vocabulary::Ue4), ["pelvis", "spine_01", "spine_02", "upperarm_l"]);
        assert_eq!(
            renamed(&["Bip01_L_UpperArm", "Bip01_L_Forearm", "Bip01_L_Hand"], Vocabulary::Unity),
            ["LeftUpperArm", "LeftLowerArm", "LeftHand"]
        );
        // VRM's thumb starts at the metacarpal; Unity's at the proximal phalanx.
        let unity = ["LeftThumbProximal", "LeftThumbIntermediate", "LeftThumbDistal", "LeftIndexProximal"];
        assert_eq!(
            renamed(&unity, Vocabulary::Vrm),
            ["leftThumbMetacarpal", "leftThumbProximal", "leftThumbDistal", "leftIndexProximal"]
        );
        assert_eq!(
            renamed(&["hip", "spine", "spine1", "chest"], Vocabulary::Smpl),
            ["pelvis", "spine1", "spine2", "spine3"]
        );
    }

    #[test]
    fn assignment_is_one_to_one_and_unmatched_names_stay_unique() {
        // `leg_L` and `knee_L` both could be the shin: the bone's own name scores higher and takes it.
        let labels = relabel(
            &chain(&["thigh_L", "knee_L", "leg_L", "Joint_1", "joint.1", "shield_arm"]),
            Vocabulary::Mixamo,
        );
        let names: Vec<&str> = labels.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, ["LeftUpLeg", "LeftKnee", "LeftLeg", "Joint1", "Joint1_2", "ShieldArm"]);
        assert_eq!(labels.iter().filter(|l| l.matched()).count(), 2);
        assert!(!labels[3].informative && labels[5].informative);
        // An unmatched cleaned name never takes a name the vocabulary gave another joint.
        assert_eq!(renamed(&["Head", "head"], Vocabulary::Ue4), ["head", "Head"]);
        assert_eq!(renamed(&["head", "head"], Vocabulary::Ue4), ["head", "Head"]);
        assert_eq!(renamed(&["head", "Head", "Head"], Vocabulary::Mixamo), ["Head", "Head_2", "Head_3"]);
        assert!(relabel(&Skeleton::default(), Vocabulary::Vrm).is_empty());
        // More joints than names (SMPL has 24): the assignment still gives each name at most once.
        let many: Vec<String> =
            (0..40).map(|i| if i % 2 == 0 { "hand_l".into() } else { format!("spine_{i}") }).collect();
        let many: Vec<&str> = many.iter().map(String::as_str).collect();
        let names = renamed(&many, Vocabulary::Smpl);
        assert_eq!(names.iter().collect::<HashSet<_>>().len(), 40);
        assert_eq!(
            names
                .iter()
                .filter(|n| ["left_wrist", "spine1", "spine2", "spine3"].contains(&n.as_str()))
                .count(),
            4
        );
    }

    proptest! {
        /// Any names (separators, digits, side letters, non-ASCII) clean without panicking, and relabelling
        /// gives every joint a distinct non-empty name.
        #[test]
        fn any_names_clean_and_relabel_to_distinct_names(
            names in proptest::collection::vec("[a-zA-Z0-9_.:\\- éß]{0,12}(--[LRlr_.A-Za-z0-9]{0,8})?", 0..12),
        ) {
            let refs: Vec<&str> = names.iter().map(String::as_str).collect();
            for vocabulary in Vocabulary::ALL {
                let labels = relabel(&chain(&refs), vocabulary);
                let distinct: HashSet<&str> = labels.iter().map(|l| l.name.as_str()).collect();
                prop_assert_eq!(distinct.len(), names.len());
                prop_assert!(labels.iter().all(|l| !l.name.is_empty()));
            }
        }
    }
}
