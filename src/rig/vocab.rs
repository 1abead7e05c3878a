//! The fixed bone-name vocabularies joints can be renamed to (`../shared/spec/rigging.md` §6.1-§6.6), and the
//! §6.7 crosswalk from a canonical joint (a semantic role: `LeftUpperArm`, `Chest`, `LeftIndex2`, ...) to its
//! name in each vocabulary. Transcribed from the spec as plain tables; the right side mirrors the left.
//!
//! The crosswalk adds one row to §6.7: `Root`, the UE mannequins' `root` above the pelvis, so that rigs with a
//! root joint keep it under its UE name. SMPL names sit one joint down the chain (its `left_shoulder` is
//! the upper arm), as §6.7 says.

use std::fmt;
use std::str::FromStr;

/// A target vocabulary of `rigel label`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vocabulary {
    Mixamo,
    Ue4,
    Ue5,
    Unity,
    Vrm,
    Smpl,
}

/// A vocabulary name that is not one of [`Vocabulary::ALL`].
#[derive(Debug, thiserror::Error)]
#[error("unknown vocabulary {0:?}; known: mixamo, ue4, ue5, unity, vrm, smpl")]
pub struct UnknownVocabulary(pub String);

impl Vocabulary {
    /// Every vocabulary, in the order of the crosswalk's columns.
    pub const ALL: [Vocabulary; 6] = [Self::Mixamo, Self::Ue4, Self::Ue5, Self::Unity, Self::Vrm, Self::Smpl];

    /// The name used on the command line.
    pub fn id(self) -> &'static str {
        match self {
            Self::Mixamo => "mixamo",
            Self::Ue4 => "ue4",
            Self::Ue5 => "ue5",
            Self::Unity => "unity",
            Self::Vrm => "vrm",
            Self::Smpl => "smpl",
        }
    }

    /// The vocabulary's bone names, each once.
    pub fn names(self) -> Vec<&'static str> {
        match self {
            Self::Mixamo => MIXAMO.to_vec(),
            Self::Ue4 => UE4.to_vec(),
            Self::Ue5 => UE5.to_vec(),
            Self::Unity => UNITY.to_vec(),
            Self::Vrm => VRM.iter().map(|&(name, _)| name).collect(),
            Self::Smpl => SMPL.iter().map(|&(name, _)| name).collect(),
        }
    }

    /// The name of the canonical joint `canonical` in this vocabulary, if the crosswalk gives one.
    pub fn name_of(self, canonical: &str) -> Option<&'static str> {
        let column = Self::ALL.iter().position(|&v| v == self).expect("every vocabulary has a column");
        CROSSWALK.iter().find(|(role, _)| *role == canonical).and_then(|(_, names)| names[column])
    }
}

impl fmt::Display for Vocabulary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.id())
    }
}

impl FromStr for Vocabulary {
    type Err = UnknownVocabulary;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|v| v.id().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownVocabulary(s.into()))
    }
}

/// Mixamo's 52 deform bones (§6.1: 22 body, 30 finger), then its 15 end and extra bones (eyes, finger tips,
/// head and toe ends), without the `mixamorig:` prefix.
pub const MIXAMO: &[&str] = &[
    "Hips",
    "Spine",
    "Spine1",
    "Spine2",
    "Neck",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LeftHandThumb1",
    "LeftHandThumb2",
    "LeftHandThumb3",
    "LeftHandIndex1",
    "LeftHandIndex2",
    "LeftHandIndex3",
    "LeftHandMiddle1",
    "LeftHandMiddle2",
    "LeftHandMiddle3",
    "LeftHandRing1",
    "LeftHandRing2",
    "LeftHandRing3",
    "LeftHandPinky1",
    "LeftHandPinky2",
    "LeftHandPinky3",
    "RightHandThumb1",
    "RightHandThumb2",
    "RightHandThumb3",
    "RightHandIndex1",
    "RightHandIndex2",
    "RightHandIndex3",
    "RightHandMiddle1",
    "RightHandMiddle2",
    "RightHandMiddle3",
    "RightHandRing1",
    "RightHandRing2",
    "RightHandRing3",
    "RightHandPinky1",
    "RightHandPinky2",
    "RightHandPinky3",
    // End and extra bones.
    "HeadTop_End",
    "LeftEye",
    "RightEye",
    "LeftHandThumb4",
    "LeftHandIndex4",
    "LeftHandMiddle4",
    "LeftHandRing4",
    "LeftHandPinky4",
    "RightHandThumb4",
    "RightHandIndex4",
    "RightHandMiddle4",
    "RightHandRing4",
    "RightHandPinky4",
    "LeftToe_End",
    "RightToe_End",
];
/// The UE4 mannequin (§6.2): body, fingers, then the auxiliary twist and IK bones.
pub const UE4: &[&str] = &[
    "root",
    "pelvis",
    "spine_01",
    "spine_02",
    "spine_03",
    "neck_01",
    "head",
    "clavicle_l",
    "clavicle_r",
    "upperarm_l",
    "upperarm_r",
    "lowerarm_l",
    "lowerarm_r",
    "hand_l",
    "hand_r",
    "thigh_l",
    "thigh_r",
    "calf_l",
    "calf_r",
    "foot_l",
    "foot_r",
    "ball_l",
    "ball_r",
    "index_01_l",
    "index_01_r",
    "index_02_l",
    "index_02_r",
    "index_03_l",
    "index_03_r",
    "middle_01_l",
    "middle_01_r",
    "middle_02_l",
    "middle_02_r",
    "middle_03_l",
    "middle_03_r",
    "pinky_01_l",
    "pinky_01_r",
    "pinky_02_l",
    "pinky_02_r",
    "pinky_03_l",
    "pinky_03_r",
    "ring_01_l",
    "ring_01_r",
    "ring_02_l",
    "ring_02_r",
    "ring_03_l",
    "ring_03_r",
    "thumb_01_l",
    "thumb_01_r",
    "thumb_02_l",
    "thumb_02_r",
    "thumb_03_l",
    "thumb_03_r",
    "lowerarm_twist_01_l",
    "lowerarm_twist_01_r",
    "upperarm_twist_01_l",
    "upperarm_twist_01_r",
    "calf_twist_01_l",
    "calf_twist_01_r",
    "thigh_twist_01_l",
    "thigh_twist_01_r",
    "ik_foot_root",
    "ik_foot_l",
    "ik_foot_r",
    "ik_hand_root",
    "ik_hand_gun",
    "ik_hand_l",
    "ik_hand_r",
];
/// UE5 Manny (§6.2): UE4's bones plus spine_04/05, neck_02, metacarpals and the twist_02 bones.
pub const UE5: &[&str] = &[
    "root",
    "pelvis",
    "spine_01",
    "spine_02",
    "spine_03",
    "spine_04",
    "spine_05",
    "neck_01",
    "neck_02",
    "head",
    "clavicle_l",
    "clavicle_r",
    "upperarm_l",
    "upperarm_r",
    "lowerarm_l",
    "lowerarm_r",
    "hand_l",
    "hand_r",
    "thigh_l",
    "thigh_r",
    "calf_l",
    "calf_r",
    "foot_l",
    "foot_r",
    "ball_l",
    "ball_r",
    "index_01_l",
    "index_01_r",
    "index_02_l",
    "index_02_r",
    "index_03_l",
    "index_03_r",
    "middle_01_l",
    "middle_01_r",
    "middle_02_l",
    "middle_02_r",
    "middle_03_l",
    "middle_03_r",
    "pinky_01_l",
    "pinky_01_r",
    "pinky_02_l",
    "pinky_02_r",
    "pinky_03_l",
    "pinky_03_r",
    "ring_01_l",
    "ring_01_r",
    "ring_02_l",
    "ring_02_r",
    "ring_03_l",
    "ring_03_r",
    "thumb_01_l",
    "thumb_01_r",
    "thumb_02_l",
    "thumb_02_r",
    "thumb_03_l",
    "thumb_03_r",
    "lowerarm_twist_01_l",
    "lowerarm_twist_01_r",
    "upperarm_twist_01_l",
    "upperarm_twist_01_r",
    "calf_twist_01_l",
    "calf_twist_01_r",
    "thigh_twist_01_l",
    "thigh_twist_01_r",
    "ik_foot_root",
    "ik_foot_l",
    "ik_foot_r",
    "ik_hand_root",
    "ik_hand_gun",
    "ik_hand_l",
    "ik_hand_r",
    "index_metacarpal_l",
    "index_metacarpal_r",
    "middle_metacarpal_l",
    "middle_metacarpal_r",
    "ring_metacarpal_l",
    "ring_metacarpal_r",
    "pinky_metacarpal_l",
    "pinky_metacarpal_r",
    "lowerarm_twist_02_l",
    "lowerarm_twist_02_r",
    "upperarm_twist_02_l",
    "upperarm_twist_02_r",
    "calf_twist_02_l",
    "calf_twist_02_r",
    "thigh_twist_02_l",
    "thigh_twist_02_r",
];
/// Unity `HumanBodyBones` (§6.3) without the `LastBone` sentinel: 25 body and 30 finger bones.
pub const UNITY: &[&str] = &[
    "Hips",
    "LeftUpperLeg",
    "RightUpperLeg",
    "LeftLowerLeg",
    "RightLowerLeg",
    "LeftFoot",
    "RightFoot",
    "Spine",
    "Chest",
    "UpperChest",
    "Neck",
    "Head",
    "LeftShoulder",
    "RightShoulder",
    "LeftUpperArm",
    "RightUpperArm",
    "LeftLowerArm",
    "RightLowerArm",
    "LeftHand",
    "RightHand",
    "LeftToes",
    "RightToes",
    "LeftEye",
    "RightEye",
    "Jaw",
    "LeftThumbProximal",
    "LeftThumbIntermediate",
    "LeftThumbDistal",
    "LeftIndexProximal",
    "LeftIndexIntermediate",
    "LeftIndexDistal",
    "LeftMiddleProximal",
    "LeftMiddleIntermediate",
    "LeftMiddleDistal",
    "LeftRingProximal",
    "LeftRingIntermediate",
    "LeftRingDistal",
    "LeftLittleProximal",
    "LeftLittleIntermediate",
    "LeftLittleDistal",
    "RightThumbProximal",
    "RightThumbIntermediate",
    "RightThumbDistal",
    "RightIndexProximal",
    "RightIndexIntermediate",
    "RightIndexDistal",
    "RightMiddleProximal",
    "RightMiddleIntermediate",
    "RightMiddleDistal",
    "RightRingProximal",
    "RightRingIntermediate",
    "RightRingDistal",
    "RightLittleProximal",
    "RightLittleIntermediate",
    "RightLittleDistal",
];
/// VRM 1.0 humanoid bones (§6.4) with their parents in the humanoid map.
pub const VRM: &[(&str, Option<&str>)] = &[
    ("hips", None),
    ("spine", Some("hips")),
    ("chest", Some("spine")),
    ("upperChest", Some("chest")),
    ("neck", Some("upperChest")),
    ("head", Some("neck")),
    ("leftEye", Some("head")),
    ("rightEye", Some("head")),
    ("jaw", Some("head")),
    ("leftUpperLeg", Some("hips")),
    ("leftLowerLeg", Some("leftUpperLeg")),
    ("leftFoot", Some("leftLowerLeg")),
    ("leftToes", Some("leftFoot")),
    ("rightUpperLeg", Some("hips")),
    ("rightLowerLeg", Some("rightUpperLeg")),
    ("rightFoot", Some("rightLowerLeg")),
    ("rightToes", Some("rightFoot")),
    ("leftShoulder", Some("upperChest")),
    ("leftUpperArm", Some("leftShoulder")),
    ("leftLowerArm", Some("leftUpperArm")),
    ("leftHand", Some("leftLowerArm")),
    ("rightShoulder", Some("upperChest")),
    ("rightUpperArm", Some("rightShoulder")),
    ("rightLowerArm", Some("rightUpperArm")),
    ("rightHand", Some("rightLowerArm")),
    ("leftThumbMetacarpal", Some("leftHand")),
    ("leftThumbProximal", Some("leftThumbMetacarpal")),
    ("leftThumbDistal", Some("leftThumbProximal")),
    ("leftIndexProximal", Some("leftHand")),
    ("leftIndexIntermediate", Some("leftIndexProximal")),
    ("leftIndexDistal", Some("leftIndexIntermediate")),
    ("leftMiddleProximal", Some("leftHand")),
    ("leftMiddleIntermediate", Some("leftMiddleProximal")),
    ("leftMiddleDistal", Some("leftMiddleIntermediate")),
    ("leftRingProximal", Some("leftHand")),
    ("leftRingIntermediate", Some("leftRingProximal")),
    ("leftRingDistal", Some("leftRingIntermediate")),
    ("leftLittleProximal", Some("leftHand")),
    ("leftLittleIntermediate", Some("leftLittleProximal")),
    ("leftLittleDistal", Some("leftLittleIntermediate")),
    ("rightThumbMetacarpal", Some("rightHand")),
    ("rightThumbProximal", Some("rightThumbMetacarpal")),
    ("rightThumbDistal", Some("rightThumbProximal")),
    ("rightIndexProximal", Some("rightHand")),
    ("rightIndexIntermediate", Some("rightIndexProximal")),
    ("rightIndexDistal", Some("rightIndexIntermediate")),
    ("rightMiddleProximal", Some("rightHand")),
    ("rightMiddleIntermediate", Some("rightMiddleProximal")),
    ("rightMiddleDistal", Some("rightMiddleIntermediate")),
    ("rightRingProximal", Some("rightHand")),
    ("rightRingIntermediate", Some("rightRingProximal")),
    ("rightRingDistal", Some("rightRingIntermediate")),
    ("rightLittleProximal", Some("rightHand")),
    ("rightLittleIntermediate", Some("rightLittleProximal")),
    ("rightLittleDistal", Some("rightLittleIntermediate")),
];
/// SMPL's 24 joints (§6.6) in index order, with the index of their parent.
pub const SMPL: &[(&str, Option<usize>)] = &[
    ("pelvis", None),
    ("left_hip", Some(0)),
    ("right_hip", Some(0)),
    ("spine1", Some(0)),
    ("left_knee", Some(1)),
    ("right_knee", Some(2)),
    ("spine2", Some(3)),
    ("left_ankle", Some(4)),
    ("right_ankle", Some(5)),
    ("spine3", Some(6)),
    ("left_foot", Some(7)),
    ("right_foot", Some(8)),
    ("neck", Some(9)),
    ("left_collar", Some(9)),
    ("right_collar", Some(9)),
    ("head", Some(12)),
    ("left_shoulder", Some(13)),
    ("right_shoulder", Some(14)),
    ("left_elbow", Some(16)),
    ("right_elbow", Some(17)),
    ("left_wrist", Some(18)),
    ("right_wrist", Some(19)),
    ("left_hand", Some(20)),
    ("right_hand", Some(21)),
];
/// The §6.7 crosswalk: a canonical joint and its name in each vocabulary, in [`Vocabulary::ALL`]'s order
/// (Mixamo, UE4, UE5, Unity, VRM, SMPL).
pub const CROSSWALK: &[(&str, [Option<&str>; 6])] = &[
    ("Root", [None, Some("root"), Some("root"), None, None, None]),
    ("Pelvis", [Some("Hips"), Some("pelvis"), Some("pelvis"), Some("Hips"), Some("hips"), Some("pelvis")]),
    (
        "Spine",
        [Some("Spine"), Some("spine_01"), Some("spine_01"), Some("Spine"), Some("spine"), Some("spine1")],
    ),
    (
        "Chest",
        [Some("Spine1"), Some("spine_02"), Some("spine_02"), Some("Chest"), Some("chest"), Some("spine2")],
    ),
    (
        "UpperChest",
        [
            Some("Spine2"),
            Some("spine_03"),
            Some("spine_03"),
            Some("UpperChest"),
            Some("upperChest"),
            Some("spine3"),
        ],
    ),
    ("Neck", [Some("Neck"), Some("neck_01"), Some("neck_01"), Some("Neck"), Some("neck"), Some("neck")]),
    ("Head", [Some("Head"), Some("head"), Some("head"), Some("Head"), Some("head"), Some("head")]),
    ("Jaw", [None, None, None, Some("Jaw"), Some("jaw"), None]),
    (
        "LeftClavicle",
        [
            Some("LeftShoulder"),
            Some("clavicle_l"),
            Some("clavicle_l"),
            Some("LeftShoulder"),
            Some("leftShoulder"),
            Some("left_collar"),
        ],
    ),
    (
        "LeftUpperArm",
        [
            Some("LeftArm"),
            Some("upperarm_l"),
            Some("upperarm_l"),
            Some("LeftUpperArm"),
            Some("leftUpperArm"),
            Some("left_shoulder"),
        ],
    ),
    (
        "LeftForearm",
        [
            Some("LeftForeArm"),
            Some("lowerarm_l"),
            Some("lowerarm_l"),
            Some("LeftLowerArm"),
            Some("leftLowerArm"),
            Some("left_elbow"),
        ],
    ),
    (
        "LeftHand",
        [
            Some("LeftHand"),
            Some("hand_l"),
            Some("hand_l"),
            Some("LeftHand"),
            Some("leftHand"),
            Some("left_wrist"),
        ],
    ),
    (
        "LeftThigh",
        [
            Some("LeftUpLeg"),
            Some("thigh_l"),
            Some("thigh_l"),
            Some("LeftUpperLeg"),
            Some("leftUpperLeg"),
            Some("left_hip"),
        ],
    ),
    (
        "LeftShin",
        [
            Some("LeftLeg"),
            Some("calf_l"),
            Some("calf_l"),
            Some("LeftLowerLeg"),
            Some("leftLowerLeg"),
            Some("left_knee"),
        ],
    ),
    (
        "LeftFoot",
        [
            Some("LeftFoot"),
            Some("foot_l"),
            Some("foot_l"),
            Some("LeftFoot"),
            Some("leftFoot"),
            Some("left_ankle"),
        ],
    ),
    (
        "LeftToes",
        [
            Some("LeftToeBase"),
            Some("ball_l"),
            Some("ball_l"),
            Some("LeftToes"),
            Some("leftToes"),
            Some("left_foot"),
        ],
    ),
    ("LeftEye", [Some("LeftEye"), None, None, Some("LeftEye"), Some("leftEye"), None]),
    (
        "LeftThumb1",
        [
            Some("LeftHandThumb1"),
            Some("thumb_01_l"),
            Some("thumb_01_l"),
            Some("LeftThumbProximal"),
            Some("leftThumbMetacarpal"),
            None,
        ],
    ),
    (
        "LeftThumb2",
        [
            Some("LeftHandThumb2"),
            Some("thumb_02_l"),
            Some("thumb_02_l"),
            Some("LeftThumbIntermediate"),
            Some("leftThumbProximal"),
            None,
        ],
    ),
    (
        "LeftThumb3",
        [
            Some("LeftHandThumb3"),
            Some("thumb_03_l"),
            Some("thumb_03_l"),
            Some("LeftThumbDistal"),
            Some("leftThumbDistal"),
            None,
        ],
    ),
    (
        "LeftIndex1",
        [
            Some("LeftHandIndex1"),
            Some("index_01_l"),
            Some("index_01_l"),
            Some("LeftIndexProximal"),
            Some("leftIndexProximal"),
            None,
        ],
    ),
    (
        "LeftIndex2",
        [
            Some("LeftHandIndex2"),
            Some("index_02_l"),
            Some("index_02_l"),
            Some("LeftIndexIntermediate"),
            Some("leftIndexIntermediate"),
            None,
        ],
    ),
    (
        "LeftIndex3",
        [
            Some("LeftHandIndex3"),
            Some("index_03_l"),
            Some("index_03_l"),
            Some("LeftIndexDistal"),
            Some("leftIndexDistal"),
            None,
        ],
    ),
    (
        "LeftMiddle1",
        [
            Some("LeftHandMiddle1"),
            Some("middle_01_l"),
            Some("middle_01_l"),
            Some("LeftMiddleProximal"),
            Some("leftMiddleProximal"),
            None,
        ],
    ),
    (
        "LeftMiddle2",
        [
            Some("LeftHandMiddle2"),
            Some("middle_02_l"),
            Some("middle_02_l"),
            Some("LeftMiddleIntermediate"),
            Some("leftMiddleIntermediate"),
            None,
        ],
    ),
    (
        "LeftMiddle3",
        [
            Some("LeftHandMiddle3"),
            Some("middle_03_l"),
            Some("middle_03_l"),
            Some("LeftMiddleDistal"),
            Some("leftMiddleDistal"),
            None,
        ],
    ),
    (
        "LeftRing1",
        [
            Some("LeftHandRing1"),
            Some("ring_01_l"),
            Some("ring_01_l"),
            Some("LeftRingProximal"),
            Some("leftRingProximal"),
            None,
        ],
    ),
    (
        "LeftRing2",
        [
            Some("LeftHandRing2"),
            Some("ring_02_l"),
            Some("ring_02_l"),
            Some("LeftRingIntermediate"),
            Some("leftRingIntermediate"),
            None,
        ],
    ),
    (
        "LeftRing3",
        [
            Some("LeftHandRing3"),
            Some("ring_03_l"),
            Some("ring_03_l"),
            Some("LeftRingDistal"),
            Some("leftRingDistal"),
            None,
        ],
    ),
    (
        "LeftLittle1",
        [
            Some("LeftHandPinky1"),
            Some("pinky_01_l"),
            Some("pinky_01_l"),
            Some("LeftLittleProximal"),
            Some("leftLittleProximal"),
            None,
        ],
    ),
    (
        "LeftLittle2",
        [
            Some("LeftHandPinky2"),
            Some("pinky_02_l"),
            Some("pinky_02_l"),
            Some("LeftLittleIntermediate"),
            Some("leftLittleIntermediate"),
            None,
        ],
    ),
    (
        "LeftLittle3",
        [
            Some("LeftHandPinky3"),
            Some("pinky_03_l"),
            Some("pinky_03_l"),
            Some("LeftLittleDistal"),
            Some("leftLittleDistal"),
            None,
        ],
    ),
    (
        "RightClavicle",
        [
            Some("RightShoulder"),
            Some("clavicle_r"),
            Some("clavicle_r"),
            Some("RightShoulder"),
            Some("rightShoulder"),
            Some("right_collar"),
        ],
    ),
    (
        "RightUpperArm",
        [
            Some("RightArm"),
            Some("upperarm_r"),
            Some("upperarm_r"),
            Some("RightUpperArm"),
            Some("rightUpperArm"),
            Some("right_shoulder"),
        ],
    ),
    (
        "RightForearm",
        [
            Some("RightForeArm"),
            Some("lowerarm_r"),
            Some("lowerarm_r"),
            Some("RightLowerArm"),
            Some("rightLowerArm"),
            Some("right_elbow"),
        ],
    ),
    (
        "RightHand",
        [
            Some("RightHand"),
            Some("hand_r"),
            Some("hand_r"),
            Some("RightHand"),
            Some("rightHand"),
            Some("right_wrist"),
        ],
    ),
    (
        "RightThigh",
        [
            Some("RightUpLeg"),
            Some("thigh_r"),
            Some("thigh_r"),
            Some("RightUpperLeg"),
            Some("rightUpperLeg"),
            Some("right_hip"),
        ],
    ),
    (
        "RightShin",
        [
            Some("RightLeg"),
            Some("calf_r"),
            Some("calf_r"),
            Some("RightLowerLeg"),
            Some("rightLowerLeg"),
            Some("right_knee"),
        ],
    ),
    (
        "RightFoot",
        [
            Some("RightFoot"),
            Some("foot_r"),
            Some("foot_r"),
            Some("RightFoot"),
            Some("rightFoot"),
            Some("right_ankle"),
        ],
    ),
    (
        "RightToes",
        [
            Some("RightToeBase"),
            Some("ball_r"),
            Some("ball_r"),
            Some("RightToes"),
            Some("rightToes"),
            Some("right_foot"),
        ],
    ),
    ("RightEye", [Some("RightEye"), None, None, Some("RightEye"), Some("rightEye"), None]),
    (
        "RightThumb1",
        [
            Some("RightHandThumb1"),
            Some("thumb_01_r"),
            Some("thumb_01_r"),
            Some("RightThumbProximal"),
            Some("rightThumbMetacarpal"),
            None,
        ],
    ),
    (
        "RightThumb2",
        [
            Some("RightHandThumb2"),
            Some("thumb_02_r"),
            Some("thumb_02_r"),
            Some("RightThumbIntermediate"),
            Some("rightThumbProximal"),
            None,
        ],
    ),
    (
        "RightThumb3",
        [
            Some("RightHandThumb3"),
            Some("thumb_03_r"),
            Some("thumb_03_r"),
            Some("RightThumbDistal"),
            Some("rightThumbDistal"),
            None,
        ],
    ),
    (
        "RightIndex1",
        [
            Some("RightHandIndex1"),
            Some("index_01_r"),
            Some("index_01_r"),
            Some("RightIndexProximal"),
            Some("rightIndexProximal"),
            None,
        ],
    ),
    (
        "RightIndex2",
        [
            Some("RightHandIndex2"),
            Some("index_02_r"),
            Some("index_02_r"),
            Some("RightIndexIntermediate"),
            Some("rightIndexIntermediate"),
            None,
        ],
    ),
    (
        "RightIndex3",
        [
            Some("RightHandIndex3"),
            Some("index_03_r"),
            Some("index_03_r"),
            Some("RightIndexDistal"),
            Some("rightIndexDistal"),
            None,
        ],
    ),
    (
        "RightMiddle1",
        [
            Some("RightHandMiddle1"),
            Some("middle_01_r"),
            Some("middle_01_r"),
            Some("RightMiddleProximal"),
            Some("rightMiddleProximal"),
            None,
        ],
    ),
    (
        "RightMiddle2",
        [
            Some("RightHandMiddle2"),
            Some("middle_02_r"),
            Some("middle_02_r"),
            Some("RightMiddleIntermediate"),
            Some("rightMiddleIntermediate"),
            None,
        ],
    ),
    (
        "RightMiddle3",
        [
            Some("RightHandMiddle3"),
            Some("middle_03_r"),
            Some("middle_03_r"),
            Some("RightMiddleDistal"),
            Some("rightMiddleDistal"),
            None,
        ],
    ),
    (
        "RightRing1",
        [
            Some("RightHandRing1"),
            Some("ring_01_r"),
            Some("ring_01_r"),
            Some("RightRingProximal"),
            Some("rightRingProximal"),
            None,
        ],
    ),
    (
        "RightRing2",
        [
            Some("RightHandRing2"),
            Some("ring_02_r"),
            Some("ring_02_r"),
            Some("RightRingIntermediate"),
            Some("rightRingIntermediate"),
            None,
        ],
    ),
    (
        "RightRing3",
        [
            Some("RightHandRing3"),
            Some("ring_03_r"),
            Some("ring_03_r"),
            Some("RightRingDistal"),
            Some("rightRingDistal"),
            None,
        ],
    ),
    (
        "RightLittle1",
        [
            Some("RightHandPinky1"),
            Some("pinky_01_r"),
            Some("pinky_01_r"),
            Some("RightLittleProximal"),
            Some("rightLittleProximal"),
            None,
        ],
    ),
    (
        "RightLittle2",
        [
            Some("RightHandPinky2"),
            Some("pinky_02_r"),
            Some("pinky_02_r"),
            Some("RightLittleIntermediate"),
            Some("rightLittleIntermediate"),
            None,
        ],
    ),
    (
        "RightLittle3",
        [
            Some("RightHandPinky3"),
            Some("pinky_03_r"),
            Some("pinky_03_r"),
            Some("RightLittleDistal"),
            Some("rightLittleDistal"),
            None,
        ],
    ),
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn vocabularies_have_the_spec_counts_and_no_duplicates() {
        // §6.1: 22 body + 30 finger + 15 end and extra; §6.2 lists 7 + 8 + 8 body, 30 finger and 15 auxiliary UE4 bones, UE5
        // adds 3 spine/neck, 8 metacarpals and 8 twist_02; §6.3 and §6.4: 55 each; §6.6: 24.
        let expected = [67, 68, 87, 55, 55, 24];
        for (vocab, count) in Vocabulary::ALL.into_iter().zip(expected) {
            let names = vocab.names();
            assert_eq!(names.len(), count, "{vocab}");
            assert_eq!(names.iter().collect::<HashSet<_>>().len(), count, "{vocab} has a duplicate");
        }
    }

    #[test]
    fn parent_maps_name_existing_bones_and_form_trees() {
        let vrm: HashSet<_> = VRM.iter().map(|&(name, _)| name).collect();
        assert_eq!(VRM.iter().filter(|(_, parent)| parent.is_none()).count(), 1);
        for (name, parent) in VRM {
            assert!(parent.is_none_or(|p| vrm.contains(p) && p != *name), "{name}");
        }
        for (i, (name, parent)) in SMPL.iter().enumerate() {
            assert_eq!(parent.is_none(), i == 0, "{name}");
            assert!(parent.is_none_or(|p| p < i), "{name}: parents precede children");
        }
        assert_eq!(SMPL[16], ("left_shoulder", Some(13)));
    }

    #[test]
    fn every_crosswalk_entry_names_a_joint_of_its_vocabulary() {
        let roles: HashSet<_> = CROSSWALK.iter().map(|(role, _)| *role).collect();
        assert_eq!(roles.len(), CROSSWALK.len());
        for (column, vocab) in Vocabulary::ALL.into_iter().enumerate() {
            let names: HashSet<_> = vocab.names().into_iter().collect();
            let mut used = HashSet::new();
            for (role, row) in CROSSWALK {
                if let Some(name) = row[column] {
                    assert!(names.contains(name), "{role}: {vocab} has no {name}");
                    assert!(used.insert(name), "{vocab} {name} is given to two roles");
                }
            }
        }
        // Spot checks against the §6.7 table and the §6.2 Mixamo -> UE4 pairs.
        assert_eq!(Vocabulary::Smpl.name_of("LeftUpperArm"), Some("left_shoulder"));
        assert_eq!(Vocabulary::Vrm.name_of("RightThumb1"), Some("rightThumbMetacarpal"));
        assert_eq!(Vocabulary::Unity.name_of("LeftLittle2"), Some("LeftLittleIntermediate"));
        assert_eq!(Vocabulary::Ue4.name_of("LeftToes"), Some("ball_l"));
        assert_eq!(Vocabulary::Mixamo.name_of("LeftIndex1"), Some("LeftHandIndex1"));
        assert_eq!(Vocabulary::Mixamo.name_of("Jaw"), None);
        assert_eq!("UE5".parse::<Vocabulary>().unwrap(), Vocabulary::Ue5);
        assert!("vroid".parse::<Vocabulary>().is_err());
    }
}
