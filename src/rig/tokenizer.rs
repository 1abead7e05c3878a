//! Skeleton tokenizer of the autoregressive skeleton decoder (Rigel3D section 4.1, rigging.md section 2.6).
//!
//! Sequence: `BOS, (qx, qy, qz, parent) * K, EOS`, one tuple per joint, in the frame of [`crate::rig`].
//! - Order: breadth-first from the root. A whole BFS level is sorted by the quantised (qz, qy, qx), z most
//!   significant (+Y up, so within a level joints further back come first, then lower, then further right),
//!   then by the parent's sequence index, then by a canonical code of the joint's quantised subtree. Joints
//!   still tied have identical subtrees, so swapping them gives the same tokens: the sequence is canonical,
//!   the same whatever the input joint order.
//! - Quantisation: 128 bins over [-0.5, 0.5] per axis, `q = clamp(floor((x + 0.5) * 128), 0, 127)`, decoded to
//!   the bin centre `(q + 0.5) / 128 - 0.5`: at most half a bin (1/256) of error inside the range; coordinates
//!   outside it are clamped to the edge bins.
//! - Parents: the root (sequence index 0) is its own parent; every other joint's parent index is smaller
//!   than its own (it sits one BFS level higher).
//! - Vocabulary (flat ids): coordinate values `0..128`, parent slots `128..128 + max_joints`, then BOS, EOS,
//!   PAD. Special ids never collide with value ids.
//! - Joints in the same bin: the tokenizer keeps both (it is lossless on topology). Merging joints closer
//!   than [`MERGE_TOLERANCE`] is a separate step ([`crate::rig::metrics::SkeletonPoints::merged`]) that the
//!   metrics apply to both sides and a decoder may apply to its output, as MagicArticulate/Puppeteer do.
//!
//! Decoding runs the [`Grammar`] over the tokens, so it accepts exactly the sequences the grammar accepts, and
//! returns a typed [`DecodeError`] for anything else; it never panics.

use crate::asset::{Joint, Skeleton};
use glam::Vec3;
use std::collections::VecDeque;
use std::ops::Range;

/// Bins per axis.
pub const GRID: u32 = 128;
/// Default maximum joint count (Anymate pads its rigs to 96 joints).
pub const DEFAULT_MAX_JOINTS: usize = 96;
/// Joints closer than this (in the longest-side-1 frame) are duplicates for merging (MagicArticulate).
pub const MERGE_TOLERANCE: f32 = 0.0025;

/// A token id in the flat vocabulary of a [`Tokenizer`].
pub type Token = u32;

/// Why a skeleton cannot be tokenised.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("the skeleton has no joints")]
    Empty,
    #[error("the skeleton has {joints} joints, more than the maximum of {max}")]
    TooManyJoints { joints: usize, max: usize },
    #[error("joint {joint} has a non-finite position")]
    NonFinite { joint: usize },
    #[error("joint {joint} has parent {parent}, which does not exist")]
    ParentOutOfRange { joint: usize, parent: usize },
    #[error("the skeleton has {roots} roots; exactly one is needed")]
    RootCount { roots: usize },
    #[error("{unreachable} joints are not reachable from the root (a cycle in the parent links)")]
    Unreachable { unreachable: usize },
}

/// Why a token sequence is not a skeleton. `position` is the token's index in the sequence.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("the sequence must start with BOS, found token {found:?}")]
    MissingBos { found: Option<Token> },
    #[error("the sequence ends without EOS after {tokens} tokens")]
    MissingEos { tokens: usize },
    #[error("token {position} ({token}) ends the sequence inside a joint tuple: bad length")]
    BadLength { position: usize, token: Token },
    #[error("the sequence has no joints")]
    Empty,
    #[error("token {position} ({token}) is not a coordinate value in 0..{GRID}")]
    CoordinateOutOfRange { position: usize, token: Token },
    #[error("token {position} ({token}) is not a parent slot of joint {joint}")]
    ParentOutOfRange { position: usize, joint: usize, token: Token },
    #[error("joint {joint} names parent {parent}, which is not earlier in the sequence")]
    ParentNotEarlier { joint: usize, parent: usize },
    #[error("joint {joint} is its own parent: only joint 0 may be a root")]
    MultipleRoots { joint: usize },
    #[error("joint 0 names parent {parent}; the root must be its own parent")]
    RootNotSelf { parent: usize },
    #[error("more than {max} joints")]
    TooManyJoints { max: usize },
    #[error("token {position} ({token}) comes after EOS")]
    TrailingTokens { position: usize, token: Token },
}

/// Result of encoding: the tokens, and for each sequence joint the index of the input joint it came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Encoded {
    pub tokens: Vec<Token>,
    pub order: Vec<usize>,
}

/// The skeleton tokenizer with a maximum joint count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tokenizer {
    max_joints: usize,
}

/// What a token id stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TokenKind {
    Coordinate(u32),
    Parent(usize),
    Bos,
    Eos,
    Pad,
    Unknown,
}

/// Quantises one coordinate to its bin.
pub fn quantise(x: f32) -> u32 {
    ((x + 0.5) * GRID as f32).floor().clamp(0.0, (GRID - 1) as f32) as u32
}

/// The centre of bin `q`.
pub fn dequantise(q: u32) -> f32 {
    (q as f32 + 0.5) / GRID as f32 - 0.5
}

fn quantise_point(p: Vec3) -> [u32; 3] {
    [quantise(p.x), quantise(p.y), quantise(p.z)]
}

impl Default for Tokenizer {
    fn default() -> Self {
        Tokenizer { max_joints: DEFAULT_MAX_JOINTS }
    }
}

impl Tokenizer {
    /// A tokenizer for skeletons of at most `max_joints` joints (at least 1).
    pub fn new(max_joints: usize) -> Self {
        Tokenizer { max_joints: max_joints.max(1) }
    }

    pub fn max_joints(&self) -> usize {
        self.max_joints
    }

    pub fn parent_token(&self, parent: usize) -> Token {
        GRID + parent as Token
    }

    pub fn bos(&self) -> Token {
        GRID + self.max_joints as Token
    }

    pub fn eos(&self) -> Token {
        self.bos() + 1
    }

    pub fn pad(&self) -> Token {
        self.bos() + 2
    }

    /// Number of token ids.
    pub fn vocab_size(&self) -> usize {
        self.pad() as usize + 1
    }

    pub fn kind(&self, token: Token) -> TokenKind {
        match token {
            t if t < GRID => TokenKind::Coordinate(t),
            t if t < self.bos() => TokenKind::Parent((t - GRID) as usize),
            t if t == self.bos() => TokenKind::Bos,
            t if t == self.eos() => TokenKind::Eos,
            t if t == self.pad() => TokenKind::Pad,
            _ => TokenKind::Unknown,
        }
    }

    /// Tokenises a single-tree skeleton in the canonical order described in the module docs.
    pub fn encode(&self, skeleton: &Skeleton) -> Result<Encoded, EncodeError> {
        let joints = &skeleton.joints;
        let n = joints.len();
        if n == 0 {
            return Err(EncodeError::Empty);
        }
        if n > self.max_joints {
            return Err(EncodeError::TooManyJoints { joints: n, max: self.max_joints });
        }
        for (j, joint) in joints.iter().enumerate() {
            if !joint.rest_position.is_finite() {
                return Err(EncodeError::NonFinite { joint: j });
            }
            if let Some(p) = joint.parent.filter(|&p| p >= n) {
                return Err(EncodeError::ParentOutOfRange { joint: j, parent: p });
            }
        }
        let roots = skeleton.roots();
        if roots.len() != 1 {
            return Err(EncodeError::RootCount { roots: roots.len() });
        }
        let children = skeleton.children();
        let quantised: Vec<[u32; 3]> = joints.iter().map(|j| quantise_point(j.rest_position)).collect();

        // Plain BFS first: it proves the parent links form one tree and gives a leaves-last order for the
        // subtree codes.
        let mut plain = Vec::with_capacity(n);
        let mut queue = VecDeque::from([roots[0]]);
        while let Some(j) = queue.pop_front() {
            plain.push(j);
            queue.extend(children[j].iter().copied());
        }
        if plain.len() != n {
            return Err(EncodeError::Unreachable { unreachable: n - plain.len() });
        }
        let subtree_rank = subtree_ranks(&plain, &children, &quantised);

        let mut order = vec![roots[0]];
        let mut sequence_index = vec![usize::MAX; n];
        sequence_index[roots[0]] = 0;
        let mut level_start = 0;
        while level_start < order.len() {
            let level_end = order.len();
            let mut next: Vec<usize> =
                order[level_start..level_end].iter().flat_map(|&j| children[j].iter().copied()).collect();
            next.sort_by_key(|&j| {
                let [qx, qy, qz] = quantised[j];
                let parent_index = joints[j].parent.map_or(0, |p| sequence_index[p]);
                (qz, qy, qx, parent_index, subtree_rank[j], j)
            });
            for &j in &next {
                sequence_index[j] = order.len();
                order.push(j);
            }
            level_start = level_end;
        }

        let mut tokens = Vec::with_capacity(4 * n + 2);
        tokens.push(self.bos());
        for (k, &j) in order.iter().enumerate() {
            let [qx, qy, qz] = quantised[j];
            tokens.extend([qx, qy, qz]);
            let parent = if k == 0 { 0 } else { sequence_index[joints[j].parent.unwrap_or(j)] };
            tokens.push(self.parent_token(parent));
        }
        tokens.push(self.eos());
        Ok(Encoded { tokens, order })
    }

    /// Decodes a full sequence (BOS ... EOS) into a skeleton with bin-centre positions and joints named
    /// `joint_<k>` in sequence order.
    pub fn decode(&self, tokens: &[Token]) -> Result<Skeleton, DecodeError> {
        let mut grammar = self.grammar();
        for &token in tokens {
            grammar.push(token)?;
        }
        if !grammar.is_complete() {
            return Err(DecodeError::MissingEos { tokens: tokens.len() });
        }
        let joints = tokens[1..tokens.len() - 1]
            .chunks_exact(4)
            .enumerate()
            .map(|(k, tuple)| Joint {
                name: format!("joint_{k}"),
                parent: (k > 0).then(|| (tuple[3] - GRID) as usize),
                rest_position: Vec3::new(dequantise(tuple[0]), dequantise(tuple[1]), dequantise(tuple[2])),
                rest_rotation: None,
                tail: None,
            })
            .collect();
        Ok(Skeleton { joints })
    }

    /// A grammar at the start of a sequence.
    pub fn grammar(&self) -> Grammar {
        Grammar { tokenizer: *self, tokens: 0, joints: 0, slot: Slot::Bos }
    }
}

/// The decoder's fuzz input layout, shared by the fuzz target and the corpus replay test: byte 0 picks
/// `max_joints = 1 + byte % 128`, the rest are little-endian u16 token ids (a trailing odd byte is ignored).
pub fn fuzz_case(data: &[u8]) -> (Tokenizer, Vec<Token>) {
    let max_joints = 1 + data.first().map_or(0, |&b| b as usize % 128);
    let tokens =
        data.get(1..).unwrap_or(&[]).chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]) as Token);
    (Tokenizer::new(max_joints), tokens.collect())
}

/// Ranks every joint's quantised subtree (position plus the sorted ranks of its children's subtrees), so
/// equal ranks mean equal subtrees. `bfs` lists every joint parents-first.
fn subtree_ranks(bfs: &[usize], children: &[Vec<usize>], quantised: &[[u32; 3]]) -> Vec<usize> {
    let mut codes: Vec<Vec<u32>> = vec![Vec::new(); quantised.len()];
    for &j in bfs.iter().rev() {
        let mut child_codes: Vec<&Vec<u32>> = children[j].iter().map(|&c| &codes[c]).collect();
        child_codes.sort();
        let [qx, qy, qz] = quantised[j];
        let mut code = vec![qz, qy, qx, child_codes.len() as u32];
        for child in child_codes {
            code.push(child.len() as u32);
            code.extend_from_slice(child);
        }
        codes[j] = code;
    }
    let mut sorted: Vec<&Vec<u32>> = codes.iter().collect();
    sorted.sort();
    sorted.dedup();
    codes.iter().map(|c| sorted.binary_search(&c).unwrap_or(0)).collect()
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Bos,
    /// Axis 0, 1, 2 = x, y, z of the next joint.
    Coordinate(u8),
    Parent,
    Done,
}

/// Legal-next-token state machine for constrained decoding: coordinate, parent (root: itself; others: an
/// earlier joint) or EOS only at a joint boundary, at most `max_joints` joints, nothing after EOS.
#[derive(Debug, Clone)]
pub struct Grammar {
    tokenizer: Tokenizer,
    tokens: usize,
    joints: usize,
    slot: Slot,
}

impl Grammar {
    /// Completed joint tuples so far.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// True once EOS closed a non-empty sequence.
    pub fn is_complete(&self) -> bool {
        self.slot == Slot::Done
    }

    /// The legal next tokens, as disjoint ascending id ranges (empty once complete).
    pub fn legal(&self) -> Vec<Range<Token>> {
        let t = &self.tokenizer;
        let bos = t.bos()..t.bos() + 1;
        let eos = t.eos()..t.eos() + 1;
        let coordinates = 0..GRID;
        // The first joint may only name itself (the root); later ones any joint already placed.
        let parents = t.parent_token(0)..t.parent_token(self.joints.max(1));
        match self.slot {
            Slot::Bos => vec![bos],
            Slot::Coordinate(0) if self.joints == t.max_joints => vec![eos],
            Slot::Coordinate(0) if self.joints > 0 => vec![coordinates, eos],
            Slot::Coordinate(_) => vec![coordinates],
            Slot::Parent => vec![parents],
            Slot::Done => Vec::new(),
        }
    }

    /// The legal next tokens as a mask over the whole vocabulary.
    pub fn mask(&self) -> Vec<bool> {
        let mut mask = vec![false; self.tokenizer.vocab_size()];
        for range in self.legal() {
            mask[range.start as usize..range.end as usize].fill(true);
        }
        mask
    }

    /// Whether `token` is legal next.
    pub fn allows(&self, token: Token) -> bool {
        self.check(token).is_ok()
    }

    /// Consumes `token`, or says why it is illegal here (the state is then unchanged).
    pub fn push(&mut self, token: Token) -> Result<(), DecodeError> {
        self.check(token)?;
        self.slot = match self.slot {
            Slot::Bos => Slot::Coordinate(0),
            Slot::Coordinate(_) if token == self.tokenizer.eos() => Slot::Done,
            Slot::Coordinate(axis) if axis < 2 => Slot::Coordinate(axis + 1),
            Slot::Coordinate(_) => Slot::Parent,
            Slot::Parent => {
                self.joints += 1;
                Slot::Coordinate(0)
            }
            Slot::Done => Slot::Done,
        };
        self.tokens += 1;
        Ok(())
    }

    fn check(&self, token: Token) -> Result<(), DecodeError> {
        let t = &self.tokenizer;
        let position = self.tokens;
        let kind = t.kind(token);
        match self.slot {
            Slot::Bos if kind == TokenKind::Bos => Ok(()),
            Slot::Bos => Err(DecodeError::MissingBos { found: Some(token) }),
            Slot::Done => Err(DecodeError::TrailingTokens { position, token }),
            Slot::Coordinate(0) if kind == TokenKind::Eos => match self.joints {
                0 => Err(DecodeError::Empty),
                _ => Ok(()),
            },
            Slot::Coordinate(0) if self.joints == t.max_joints => {
                Err(DecodeError::TooManyJoints { max: t.max_joints })
            }
            Slot::Coordinate(_) if kind == TokenKind::Eos => Err(DecodeError::BadLength { position, token }),
            Slot::Coordinate(_) => match kind {
                TokenKind::Coordinate(_) => Ok(()),
                _ => Err(DecodeError::CoordinateOutOfRange { position, token }),
            },
            Slot::Parent => match kind {
                TokenKind::Eos => Err(DecodeError::BadLength { position, token }),
                TokenKind::Parent(0) if self.joints == 0 => Ok(()),
                TokenKind::Parent(parent) if self.joints == 0 => Err(DecodeError::RootNotSelf { parent }),
                TokenKind::Parent(parent) if parent < self.joints => Ok(()),
                TokenKind::Parent(parent) if parent == self.joints => {
                    Err(DecodeError::MultipleRoots { joint: self.joints })
                }
                TokenKind::Parent(parent) => {
                    Err(DecodeError::ParentNotEarlier { joint: self.joints, parent })
                }
                _ => Err(DecodeError::ParentOutOfRange { position, joint: self.joints, token }),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn joint(parent: Option<usize>, p: [f32; 3]) -> Joint {
        Joint { name: String::new(), parent, rest_position: Vec3::from(p), rest_rotation: None, tail: None }
    }

    /// A random tree: joint j > 0 hangs off a random earlier joint, positions anywhere in the frame.
    fn arb_skeleton(max: usize) -> impl Strategy<Value = Skeleton> {
        (1..=max).prop_flat_map(|n| {
            let parents: Vec<BoxedStrategy<usize>> = (1..n).map(|j| (0..j).boxed()).collect();
            let positions = proptest::collection::vec(proptest::array::uniform3(-0.5f32..0.5), n);
            (parents, positions).prop_map(|(parents, positions)| Skeleton {
                joints: positions
                    .iter()
                    .enumerate()
                    .map(|(j, &p)| joint((j > 0).then(|| parents[j - 1]), p))
                    .collect(),
            })
        })
    }

    /// The same skeleton with its joints listed in the order `perm` (new index i holds old joint perm[i]).
    fn permuted(skeleton: &Skeleton, perm: &[usize]) -> Skeleton {
        let mut new_index = vec![0; perm.len()];
        for (i, &old) in perm.iter().enumerate() {
            new_index[old] = i;
        }
        Skeleton {
            joints: perm
                .iter()
                .map(|&old| {
                    let j = &skeleton.joints[old];
                    joint(j.parent.map(|p| new_index[p]), j.rest_position.to_array())
                })
                .collect(),
        }
    }

    /// Skeletons whose joints share few bins (coordinates in {-0.25, 0, 0.25}), so ties are common.
    fn arb_coarse_skeleton() -> impl Strategy<Value = Skeleton> {
        arb_skeleton(40).prop_map(|mut s| {
            for j in &mut s.joints {
                j.rest_position = (j.rest_position * 2.0).round() * 0.25;
            }
            s
        })
    }

    fn arb_skeleton_and_permutation() -> impl Strategy<Value = (Skeleton, Vec<usize>)> {
        prop_oneof![arb_skeleton(40), arb_coarse_skeleton()].prop_flat_map(|s| {
            let n = s.joints.len();
            (Just(s), Just((0..n).collect::<Vec<_>>()).prop_shuffle())
        })
    }

    proptest! {
        #[test]
        fn round_trip_is_the_quantised_skeleton(s in arb_skeleton(40)) {
            let tokenizer = Tokenizer::new(40);
            let encoded = tokenizer.encode(&s).unwrap();
            let decoded = tokenizer.decode(&encoded.tokens).unwrap();
            prop_assert_eq!(decoded.joints.len(), s.joints.len());
            let mut sequence_index = vec![0; s.joints.len()];
            for (k, &j) in encoded.order.iter().enumerate() {
                sequence_index[j] = k;
            }
            for (k, &j) in encoded.order.iter().enumerate() {
                let original = s.joints[j].rest_position;
                let expected = Vec3::new(
                    dequantise(quantise(original.x)),
                    dequantise(quantise(original.y)),
                    dequantise(quantise(original.z)),
                );
                prop_assert_eq!(decoded.joints[k].rest_position, expected);
                prop_assert!((decoded.joints[k].rest_position - original).abs().max_element() <= 0.5 / 128.0 + 1e-7);
                prop_assert_eq!(decoded.joints[k].parent, s.joints[j].parent.map(|p| sequence_index[p]));
            }
        }

        #[test]
        fn order_is_canonical((s, perm) in arb_skeleton_and_permutation()) {
            let tokenizer = Tokenizer::new(40);
            let a = tokenizer.encode(&s).unwrap();
            let b = tokenizer.encode(&permuted(&s, &perm)).unwrap();
            prop_assert_eq!(a.tokens, b.tokens);
        }

        #[test]
        fn decoded_tree_is_topological_with_one_root(s in arb_skeleton(40)) {
            let tokenizer = Tokenizer::new(40);
            let decoded = tokenizer.decode(&tokenizer.encode(&s).unwrap().tokens).unwrap();
            prop_assert_eq!(decoded.roots(), vec![0]);
            for (k, j) in decoded.joints.iter().enumerate().skip(1) {
                prop_assert!(j.parent.unwrap() < k);
            }
        }

        #[test]
        fn levels_are_sorted_by_z_y_x(s in arb_skeleton(40)) {
            let tokenizer = Tokenizer::new(40);
            let decoded = tokenizer.decode(&tokenizer.encode(&s).unwrap().tokens).unwrap();
            let mut depth = vec![0usize; decoded.joints.len()];
            for k in 1..decoded.joints.len() {
                depth[k] = depth[decoded.joints[k].parent.unwrap()] + 1;
            }
            for k in 1..decoded.joints.len() {
                prop_assert!(depth[k - 1] <= depth[k]);
                if depth[k - 1] == depth[k] {
                    let key = |p: Vec3| (p.z, p.y, p.x);
                    let (a, b) = (key(decoded.joints[k - 1].rest_position), key(decoded.joints[k].rest_position));
                    prop_assert!(a <= b);
                }
            }
        }

        #[test]
        fn grammar_accepts_every_encoding(s in arb_skeleton(40)) {
            let tokenizer = Tokenizer::new(40);
            let mut grammar = tokenizer.grammar();
            for &t in &tokenizer.encode(&s).unwrap().tokens {
                prop_assert!(grammar.mask()[t as usize]);
                grammar.push(t).unwrap();
            }
            prop_assert!(grammar.is_complete());
        }

        /// Sampling only legal tokens always yields a sequence that decodes; the mask, `allows` and `push`
        /// agree on every token id.
        #[test]
        fn decode_accepts_what_the_grammar_accepts(choices in proptest::collection::vec(any::<u32>(), 1..200)) {
            let tokenizer = Tokenizer::new(12);
            let mut grammar = tokenizer.grammar();
            let mut tokens = Vec::new();
            for choice in choices {
                if grammar.is_complete() {
                    break;
                }
                let mask = grammar.mask();
                for t in 0..tokenizer.vocab_size() as Token + 2 {
                    prop_assert_eq!(mask.get(t as usize).copied().unwrap_or(false), grammar.allows(t));
                }
                let legal: Vec<Token> = grammar.legal().into_iter().flatten().collect();
                let token = legal[choice as usize % legal.len()];
                grammar.push(token).unwrap();
                tokens.push(token);
            }
            if grammar.is_complete() {
                let decoded = tokenizer.decode(&tokens).unwrap();
                prop_assert_eq!(decoded.joints.len() * 4 + 2, tokens.len());
            } else {
                prop_assert!(tokenizer.decode(&tokens).is_err());
            }
        }

        #[test]
        fn arbitrary_tokens_never_panic(tokens in proptest::collection::vec(0u32..150, 0..60)) {
            let _ = Tokenizer::new(8).decode(&tokens);
        }
    }

    #[test]
    fn special_ids_are_disjoint_from_values() {
        let t = Tokenizer::new(96);
        let specials = [t.bos(), t.eos(), t.pad()];
        for s in specials {
            assert!(s >= GRID + 96);
            assert!(!matches!(t.kind(s), TokenKind::Coordinate(_) | TokenKind::Parent(_)));
        }
        assert_eq!(t.vocab_size(), 128 + 96 + 3);
        assert_eq!(t.kind(t.vocab_size() as Token), TokenKind::Unknown);
    }

    #[test]
    fn quantisation_uses_floor_and_bin_centres() {
        assert_eq!(quantise(-0.5), 0);
        assert_eq!(quantise(0.5), 127);
        assert_eq!(quantise(7.0), 127);
        assert_eq!(quantise(0.0), 64);
        assert_eq!(dequantise(64), 0.5 / 128.0);
    }

    #[test]
    fn decode_errors_are_typed() {
        let t = Tokenizer::new(3);
        let (bos, eos, p) = (t.bos(), t.eos(), |i| t.parent_token(i));
        let cases: Vec<(Vec<Token>, DecodeError)> = vec![
            (vec![], DecodeError::MissingEos { tokens: 0 }),
            (vec![1], DecodeError::MissingBos { found: Some(1) }),
            (vec![bos, eos], DecodeError::Empty),
            (vec![bos, 1, 2, eos], DecodeError::BadLength { position: 3, token: eos }),
            (vec![bos, 1, 200, 3], DecodeError::CoordinateOutOfRange { position: 2, token: 200 }),
            (vec![bos, 1, 2, 3, 4], DecodeError::ParentOutOfRange { position: 4, joint: 0, token: 4 }),
            (vec![bos, 1, 2, 3, p(1)], DecodeError::RootNotSelf { parent: 1 }),
            (vec![bos, 1, 2, 3, p(0), 1, 2, 3, p(1)], DecodeError::MultipleRoots { joint: 1 }),
            (vec![bos, 1, 2, 3, p(0), 1, 2, 3, p(2)], DecodeError::ParentNotEarlier { joint: 1, parent: 2 }),
            (vec![bos, 1, 2, 3, p(0), eos, 5], DecodeError::TrailingTokens { position: 6, token: 5 }),
            (vec![bos, 1, 2, 3, p(0), 1, 2, 3], DecodeError::MissingEos { tokens: 8 }),
        ];
        for (tokens, error) in cases {
            assert_eq!(t.decode(&tokens), Err(error), "{tokens:?}");
        }
        let full: Vec<Token> = [vec![bos], [1, 2, 3, p(0)].repeat(3), vec![4]].concat();
        assert_eq!(t.decode(&full), Err(DecodeError::TooManyJoints { max: 3 }));
    }

    #[test]
    fn encode_rejects_forests_cycles_and_oversize() {
        let t = Tokenizer::new(2);
        let forest = Skeleton { joints: vec![joint(None, [0.0; 3]), joint(None, [0.1; 3])] };
        assert_eq!(t.encode(&forest), Err(EncodeError::RootCount { roots: 2 }));
        let cycle = Skeleton {
            joints: vec![joint(None, [0.0; 3]), joint(Some(0), [0.1; 3]), joint(Some(1), [0.2; 3])],
        };
        assert_eq!(t.encode(&cycle), Err(EncodeError::TooManyJoints { joints: 3, max: 2 }));
        let cycle = Skeleton {
            joints: vec![joint(None, [0.0; 3]), joint(Some(2), [0.1; 3]), joint(Some(1), [0.2; 3])],
        };
        assert_eq!(Tokenizer::new(3).encode(&cycle), Err(EncodeError::Unreachable { unreachable: 2 }));
        assert_eq!(t.encode(&Skeleton::default()), Err(EncodeError::Empty));
        let nan = Skeleton { joints: vec![joint(None, [f32::NAN, 0.0, 0.0])] };
        assert_eq!(t.encode(&nan), Err(EncodeError::NonFinite { joint: 0 }));
    }

    #[test]
    fn joints_sharing_a_bin_are_both_kept() {
        let t = Tokenizer::default();
        let s = Skeleton {
            joints: vec![joint(None, [0.0; 3]), joint(Some(0), [0.1; 3]), joint(Some(0), [0.1001; 3])],
        };
        let decoded = t.decode(&t.encode(&s).unwrap().tokens).unwrap();
        assert_eq!(decoded.joints.len(), 3);
        assert_eq!(decoded.joints[1].rest_position, decoded.joints[2].rest_position);
    }
}
