//! D_skin, the point-bone skinning decoder (Rigel3D §5, rigel3d.md §5 and §14): per-point weights over
//! any number of bones, as a softmax of point-bone dot products.
//!
//! Shapes (one asset): points `[N, 3]` with normals `[N, 3]`; bones `[B, 3]` heads and tails with bone
//! features `[B, C]`; the surface context, tokens `[S, 3]` positions with features `[S, C]`. Width `D`.
//! - Embeddings: `h_p = φ_P([p, n]) + γ(p)`, `h_b = φ_B([head, tail]) + γ(head) + γ(tail) + φ_F(f_b)`,
//!   surface tokens `φ_S(f_s) + γ(s)`; `γ` is a learned map of the sinusoidal encoding
//!   ([`crate::features::position_encoding`]), shared by all three.
//! - Each layer: bones self-attend, then cross-attend to the surface; points cross-attend to the bones,
//!   then to the surface; each step pre-LN and residual, then an MLP. No point attends to another point,
//!   so any vertex chunking gives the same weights.
//! - Weights: `softmax_b(<ψ_P(h_p), ψ_B(h_b)> / sqrt(D))`.
//!
//! The surface and skeleton contexts. The paper cross-attends to the two structured latents Z_surf and
//! Z_skel; until their encoders exist this model reads what those encoders read: the lifted features of
//! the surface voxels (the surface context) and, per bone, a bone feature (through `φ_F`): the
//! weightless one of skin-only mode, [`voronoi_bone_features`] (rigel3d.md §15), so it works from a mesh
//! and a skeleton alone and never sees the weights it predicts. Bones are one per joint
//! (the skin's columns): a joint's head to the mean of its children's heads (its own head for a leaf).
//!
//! Weight names live here (`point_embed`, `bone_embed`, `bone_feature`, `surface_embed`, `position`,
//! `layers.{i}.{bone_self, bone_surface, point_bone, point_surface}` with their norms and MLPs,
//! `point_out`, `bone_out`).

pub mod train;

use serde::{Deserialize, Serialize};

use crate::features::position_encoding;
use crate::nn::{
    Activation, BuildResult, Forward, LayerNorm, LayerNormConfig, Linear, Mlp, MultiHeadAttention, VarBuilder,
};
use crate::tensor::{AttentionSpec, Result, Tensor};
use glam::Vec3;

/// Sizes of D_skin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkinDecoderConfig {
    /// Token width `D`.
    pub width: usize,
    pub heads: usize,
    pub layers: usize,
    /// Width `C` of the lifted point features it reads.
    pub feature_width: usize,
    /// Octaves of the sinusoidal position encoding under `γ`.
    pub frequencies: usize,
}

impl SkinDecoderConfig {
    /// The tiny CPU size (rigel3d.md §14: D_p 128, 2-3 layers; halved width for a two-core budget).
    pub fn tiny(feature_width: usize) -> Self {
        SkinDecoderConfig { width: 64, heads: 4, layers: 2, feature_width, frequencies: 6 }
    }
}

/// One asset's bones and surface context, in the TRELLIS frame (the points are weighted separately, in
/// any chunks: [`SkinDecoder::log_weights`]).
#[derive(Clone, Debug)]
pub struct SkinContext {
    /// `[B, 3]`, `[B, 3]`, `[B, C]`.
    pub bone_heads: Tensor,
    pub bone_tails: Tensor,
    pub bone_features: Tensor,
    /// `[S, 3]`, `[S, C]`.
    pub surface_positions: Tensor,
    pub surface_features: Tensor,
}

/// A pre-LN residual attention step: `x + attn(LN(x), context)`.
struct AttentionStep {
    norm: LayerNorm,
    attention: MultiHeadAttention,
}

impl AttentionStep {
    fn new(vb: &VarBuilder, width: usize, heads: usize, cross: bool) -> BuildResult<Self> {
        let norm = LayerNorm::new(&vb.pp("norm"), width, LayerNormConfig::affine(1e-6))?;
        let attention = match cross {
            true => MultiHeadAttention::cross_attention(&vb.pp("attn"), width, width, heads)?,
            false => MultiHeadAttention::self_attention(&vb.pp("attn"), width, heads, false)?,
        };
        Ok(AttentionStep { norm, attention })
    }

    fn forward(&self, x: &Tensor, context: Option<&Tensor>) -> Result<Tensor> {
        let kv_len = context.map_or(x.shape()[0], |c| c.shape()[0]);
        let spec = AttentionSpec::single(x.shape()[0], kv_len, false);
        x.add(&self.attention.forward(&self.norm.forward(x)?, context, &spec)?)
    }
}

/// `x + MLP(LN(x))`, ratio 4, GELU-tanh.
struct FeedForward {
    norm: LayerNorm,
    mlp: Mlp,
}

impl FeedForward {
    fn new(vb: &VarBuilder, width: usize) -> BuildResult<Self> {
        Ok(FeedForward {
            norm: LayerNorm::new(&vb.pp("norm"), width, LayerNormConfig::affine(1e-6))?,
            mlp: Mlp::new(&vb.pp("mlp"), &[width, 4 * width, width], Activation::GeluTanh)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.add(&self.mlp.forward(&self.norm.forward(x)?)?)
    }
}

struct Layer {
    bone_self: AttentionStep,
    bone_surface: AttentionStep,
    bone_mlp: FeedForward,
    point_bone: AttentionStep,
    point_surface: AttentionStep,
    point_mlp: FeedForward,
}

/// The skinning decoder.
pub struct SkinDecoder {
    pub config: SkinDecoderConfig,
    point_embed: Linear,
    bone_embed: Linear,
    bone_feature: Linear,
    surface_embed: Linear,
    position: Linear,
    layers: Vec<Layer>,
    point_norm: LayerNorm,
    bone_norm: LayerNorm,
    point_out: Linear,
    bone_out: Linear,
}

impl SkinDecoder {
    pub fn new(vb: &VarBuilder, config: SkinDecoderConfig) -> BuildResult<Self> {
        let (d, c) = (config.width, config.feature_width);
        let layers = (0..config.layers)
            .map(|i| {
                let vb = vb.pp("layers").pp(i);
                Ok(Layer {
                    bone_self: AttentionStep::new(&vb.pp("bone_self"), d, config.heads, false)?,
                    bone_surface: AttentionStep::new(&vb.pp("bone_surface"), d, config.heads, true)?,
                    bone_mlp: FeedForward::new(&vb.pp("bone_mlp"), d)?,
                    point_bone: AttentionStep::new(&vb.pp("point_bone"), d, config.heads, true)?,
                    point_surface: AttentionStep::new(&vb.pp("point_surface"), d, config.heads, true)?,
                    point_mlp: FeedForward::new(&vb.pp("point_mlp"), d)?,
                })
            })
            .collect::<BuildResult<_>>()?;
        let norm = |name: &str| LayerNorm::new(&vb.pp(name), d, LayerNormConfig::affine(1e-6));
        Ok(SkinDecoder {
            config,
            point_embed: Linear::new(&vb.pp("point_embed"), 6, d)?,
            bone_embed: Linear::new(&vb.pp("bone_embed"), 6, d)?,
            bone_feature: Linear::new(&vb.pp("bone_feature"), c, d)?,
            surface_embed: Linear::new(&vb.pp("surface_embed"), c, d)?,
            position: Linear::new(&vb.pp("position"), 6 * config.frequencies, d)?,
            layers,
            point_norm: norm("point_norm")?,
            bone_norm: norm("bone_norm")?,
            point_out: Linear::new(&vb.pp("point_out"), d, d)?,
            bone_out: Linear::new(&vb.pp("bone_out"), d, d)?,
        })
    }

    /// `γ(p)` for `p: [N, 3]`.
    fn gamma(&self, p: &Tensor) -> Result<Tensor> {
        let f = self.config.frequencies;
        let values = p.to_vec();
        let mut encoded = vec![0.0; values.len() / 3 * 6 * f];
        for (row, xyz) in encoded.chunks_exact_mut(6 * f).zip(values.chunks_exact(3)) {
            position_encoding(Vec3::from_slice(xyz), f, row);
        }
        self.position.forward(&Tensor::from_vec(encoded, &[values.len() / 3, 6 * f])?)
    }

    /// The context tokens: surface `[S, D]` and refined bones `[B, D]`; computed once per asset, then
    /// shared by every chunk of points.
    pub fn encode_context(&self, context: &SkinContext) -> Result<(Tensor, Vec<Tensor>)> {
        let surface = self
            .surface_embed
            .forward(&context.surface_features)?
            .add(&self.gamma(&context.surface_positions)?)?;
        let ends = Tensor::concat(&[context.bone_heads.clone(), context.bone_tails.clone()], -1)?;
        let mut bones = self
            .bone_embed
            .forward(&ends)?
            .add(&self.gamma(&context.bone_heads)?)?
            .add(&self.gamma(&context.bone_tails)?)?
            .add(&self.bone_feature.forward(&context.bone_features)?)?;
        let mut per_layer = Vec::with_capacity(self.layers.len() + 1);
        for layer in &self.layers {
            bones = layer.bone_self.forward(&bones, None)?;
            bones = layer.bone_surface.forward(&bones, Some(&surface))?;
            bones = layer.bone_mlp.forward(&bones)?;
            per_layer.push(bones.clone());
        }
        per_layer.push(self.bone_out.forward(&self.bone_norm.forward(&bones)?)?);
        Ok((surface, per_layer))
    }

    /// Log-weights `[N, B]` (rows log-sum to 0) of `points`/`normals: [N, 3]` given the context of
    /// [`SkinDecoder::encode_context`].
    pub fn log_weights(
        &self,
        points: &Tensor,
        normals: &Tensor,
        surface: &Tensor,
        bones: &[Tensor],
    ) -> Result<Tensor> {
        let mut h = self
            .point_embed
            .forward(&Tensor::concat(&[points.clone(), normals.clone()], -1)?)?
            .add(&self.gamma(points)?)?;
        for (layer, bones) in self.layers.iter().zip(bones) {
            h = layer.point_bone.forward(&h, Some(bones))?;
            h = layer.point_surface.forward(&h, Some(surface))?;
            h = layer.point_mlp.forward(&h)?;
        }
        let psi = self.point_out.forward(&self.point_norm.forward(&h)?)?;
        let bone_out = bones.last().expect("encode_context adds the output bones");
        let logits = psi.matmul(&bone_out.t()?)?.scale(1.0 / (self.config.width as f32).sqrt());
        logits.log_softmax(-1)
    }
}

/// Bones of a joint tree, one per joint: (head, tail) with the tail at the mean of the children's
/// heads, or the head itself for a leaf.
pub fn joint_bones(positions: &[Vec3], parents: &[Option<usize>]) -> (Vec<Vec3>, Vec<Vec3>) {
    let mut sums = vec![(Vec3::ZERO, 0u32); positions.len()];
    for (j, parent) in parents.iter().enumerate() {
        if let Some(p) = *parent {
            sums[p].0 += positions[j];
            sums[p].1 += 1;
        }
    }
    let tails = positions
        .iter()
        .zip(&sums)
        .map(|(&head, &(sum, n))| if n == 0 { head } else { sum / n as f32 })
        .collect();
    (positions.to_vec(), tails)
}

/// Bone features for skin-only mode without weights (rigel3d.md §15): per bone, the mean feature of the
/// vertices nearest to it (a bone-distance Voronoi partition; ties to the lower bone), `[B, width]`; a
/// bone nearest to no vertex gets zeros. Training uses the same rule, so no ground-truth weight reaches
/// the model's inputs.
pub fn voronoi_bone_features(
    vertices: &[Vec3],
    vertex_features: &[f32],
    heads: &[Vec3],
    tails: &[Vec3],
    width: usize,
) -> Vec<f32> {
    let mut sums = vec![0.0f64; heads.len() * width];
    let mut counts = vec![0u32; heads.len()];
    for (v, &p) in vertices.iter().enumerate() {
        let nearest = heads
            .iter()
            .zip(tails)
            .map(|(&a, &b)| {
                let ab = b - a;
                let t = if ab.length_squared() > 0.0 {
                    ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (a + t * ab).distance_squared(p)
            })
            .enumerate()
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .map(|(b, _)| b);
        let Some(b) = nearest else { return Vec::new() };
        counts[b] += 1;
        for (s, f) in
            sums[b * width..(b + 1) * width].iter_mut().zip(&vertex_features[v * width..(v + 1) * width])
        {
            *s += *f as f64;
        }
    }
    sums.chunks_exact(width)
        .zip(&counts)
        .flat_map(|(row, &n)| row.iter().map(move |s| if n == 0 { 0.0 } else { (s / n as f64) as f32 }))
        .collect()
}

/// Points as a `[N, 3]` tensor.
pub fn points_tensor(points: &[Vec3]) -> Result<Tensor> {
    Tensor::from_vec(points.iter().flat_map(|p| p.to_array()).collect(), &[points.len(), 3])
}

#[cfg(test)]
mod tests;
