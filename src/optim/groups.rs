//! Parameter groups chosen by name: each parameter of a model joins the first group whose rule
//! matches it, else the group `default`; a group scales the learning rate, overrides the
//! optimiser's weight decay, or freezes its parameters (never stepped, no optimiser state, no EMA,
//! not counted in gradient clipping).
//!
//! Names are the hierarchical parameter paths of [`crate::nn::Module`] (`blocks.3.attn.to_qkv.weight`).
//! A glob pattern matches a whole name: `*` within one path segment, `**` across segments, any
//! other character itself. The groups take the plain `(name, param)` list, however a model makes it.

use std::collections::HashSet;
use std::sync::Arc;

use crate::nn::{Module, Param};

/// The group of parameters no rule matched.
pub const DEFAULT_GROUP: &str = "default";

/// How an optimiser treats a group.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupOptions {
    /// Multiplies the optimiser's learning rate.
    pub lr_scale: f32,
    /// Replaces the optimiser's weight decay (`None`: the optimiser's).
    pub weight_decay: Option<f32>,
    pub frozen: bool,
}

impl Default for GroupOptions {
    fn default() -> Self {
        GroupOptions { lr_scale: 1.0, weight_decay: None, frozen: false }
    }
}

type Predicate = Arc<dyn Fn(&str, &[usize]) -> bool + Send + Sync>;

#[derive(Clone)]
enum Select {
    Glob(String),
    /// [`is_bias_norm_or_embedding`]; a model without such parameters is fine.
    BiasNormEmbedding,
    Predicate(Predicate),
}

/// Which parameters form a group, and its options.
#[derive(Clone)]
pub struct GroupRule {
    name: String,
    select: Select,
    options: GroupOptions,
}

impl GroupRule {
    /// Parameters whose name matches the glob `pattern`; an error if none does (a typo).
    pub fn glob(name: &str, pattern: &str) -> GroupRule {
        GroupRule::with(name, Select::Glob(pattern.to_string()))
    }

    /// Parameters for which `f(name, shape)` holds; an error if none does.
    pub fn predicate(name: &str, f: impl Fn(&str, &[usize]) -> bool + Send + Sync + 'static) -> GroupRule {
        GroupRule::with(name, Select::Predicate(Arc::new(f)))
    }

    /// The usual exemption, group `no_decay`: biases, norm parameters and embedding tables without
    /// weight decay ([`is_bias_norm_or_embedding`]).
    pub fn no_decay() -> GroupRule {
        GroupRule::with("no_decay", Select::BiasNormEmbedding).weight_decay(0.0)
    }

    fn with(name: &str, select: Select) -> GroupRule {
        GroupRule { name: name.to_string(), select, options: GroupOptions::default() }
    }

    pub fn lr_scale(mut self, scale: f32) -> GroupRule {
        self.options.lr_scale = scale;
        self
    }

    pub fn weight_decay(mut self, decay: f32) -> GroupRule {
        self.options.weight_decay = Some(decay);
        self
    }

    pub fn frozen(mut self) -> GroupRule {
        self.options.frozen = true;
        self
    }

    fn matches(&self, name: &str, shape: &[usize]) -> bool {
        match &self.select {
            Select::Glob(pattern) => glob_match(pattern.as_bytes(), name.as_bytes()),
            Select::BiasNormEmbedding => is_bias_norm_or_embedding(name, shape),
            Select::Predicate(f) => f(name, shape),
        }
    }
}

/// Biases, normalisation parameters and embedding tables, by name and shape: every vector (rank
/// <= 1: biases, norm gains), every parameter named `bias`, and the parameters of a module whose name
/// contains `norm` or `emb` (`blocks.0.norm1.weight`, `attn.q_rms_norm.gamma` of shape `[H, D]`,
/// `tok_emb.weight`; but not `t_embedder.mlp.0.weight`, a Linear inside an embedder). A table under
/// another name (`tokens.weight`) needs its own rule.
pub fn is_bias_norm_or_embedding(name: &str, shape: &[usize]) -> bool {
    let mut segments = name.rsplit('.');
    let last = segments.next().unwrap_or("");
    let owner = segments.next().unwrap_or("");
    shape.len() <= 1 || last == "bias" || owner.contains("norm") || owner.contains("emb")
}

/// Whether the glob `pattern` matches all of `name` (see the module doc).
fn glob_match(pattern: &[u8], name: &[u8]) -> bool {
    match pattern {
        [] => name.is_empty(),
        [b'*', b'*', rest @ ..] => (0..=name.len()).any(|i| glob_match(rest, &name[i..])),
        [b'*', rest @ ..] => {
            let segment = name.iter().position(|&c| c == b'.').unwrap_or(name.len());
            (0..=segment).any(|i| glob_match(rest, &name[i..]))
        }
        [c, rest @ ..] => name.first() == Some(c) && glob_match(rest, &name[1..]),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GroupError {
    #[error("parameter group `{0}` matches no parameter")]
    Unmatched(String),
    #[error("two parameter groups are named `{0}`")]
    DuplicateGroup(String),
    #[error("two parameters are named `{0}`")]
    DuplicateParam(String),
    #[error("parameter group `{group}`: learning-rate scale {scale} is not finite and >= 0")]
    BadScale { group: String, scale: f32 },
}

/// A model's parameters sorted into groups (see the module doc); visiting it as a [`Module`] gives
/// every parameter in the model's order, frozen ones included.
#[derive(Clone)]
pub struct ParamGroups {
    /// Parameters in the model's order with the index of their group.
    params: Vec<(String, Param, usize)>,
    /// Group names and options: the rules' order, `default` last.
    groups: Vec<(String, GroupOptions)>,
}

impl ParamGroups {
    /// Sorts `params` by `rules` (the first matching rule wins).
    pub fn new(params: Vec<(String, Param)>, rules: &[GroupRule]) -> Result<ParamGroups, GroupError> {
        let mut names = HashSet::new();
        for rule in rules {
            if rule.name == DEFAULT_GROUP || !names.insert(rule.name.as_str()) {
                return Err(GroupError::DuplicateGroup(rule.name.clone()));
            }
            let scale = rule.options.lr_scale;
            if !(scale.is_finite() && scale >= 0.0) {
                return Err(GroupError::BadScale { group: rule.name.clone(), scale });
            }
        }
        let mut seen = HashSet::new();
        let mut sorted = Vec::with_capacity(params.len());
        for (name, param) in params {
            if !seen.insert(name.clone()) {
                return Err(GroupError::DuplicateParam(name));
            }
            let shape = param.shape();
            let group = rules.iter().position(|r| r.matches(&name, &shape)).unwrap_or(rules.len());
            sorted.push((name, param, group));
        }
        for (index, rule) in rules.iter().enumerate() {
            let exempt = matches!(rule.select, Select::BiasNormEmbedding);
            if !exempt && !sorted.iter().any(|(_, _, g)| *g == index) {
                return Err(GroupError::Unmatched(rule.name.clone()));
            }
        }
        let mut groups: Vec<(String, GroupOptions)> =
            rules.iter().map(|r| (r.name.clone(), r.options)).collect();
        groups.push((DEFAULT_GROUP.to_string(), GroupOptions::default()));
        Ok(ParamGroups { params: sorted, groups })
    }

    /// Every parameter in the group `default`.
    pub fn single(params: Vec<(String, Param)>) -> ParamGroups {
        let params = params.into_iter().map(|(n, p)| (n, p, 0)).collect();
        ParamGroups { params, groups: vec![(DEFAULT_GROUP.to_string(), GroupOptions::default())] }
    }

    /// Group names with their options, in rule order (`default` last).
    pub fn groups(&self) -> impl Iterator<Item = (&str, &GroupOptions)> {
        self.groups.iter().map(|(n, o)| (n.as_str(), o))
    }

    /// The names of the parameters in group `group`, in model order.
    pub fn members(&self, group: &str) -> Vec<&str> {
        self.params
            .iter()
            .filter(|(_, _, g)| self.groups[*g].0 == group)
            .map(|(n, _, _)| n.as_str())
            .collect()
    }

    /// The parameters that are not frozen, with their group's options, in model order.
    pub fn trainable_params(&self) -> impl Iterator<Item = (&str, &Param, &GroupOptions)> {
        self.params
            .iter()
            .map(|(n, p, g)| (n.as_str(), p, &self.groups[*g].1))
            .filter(|(_, _, options)| !options.frozen)
    }

    /// The trainable parameters as a [`Module`] (for clipping, EMA).
    pub fn trainable(&self) -> Trainable<'_> {
        Trainable(self)
    }
}

impl Module for ParamGroups {
    fn named_params(&self) -> Vec<(String, Param)> {
        self.params.iter().map(|(name, param, _)| (name.clone(), param.clone())).collect()
    }
}

/// The non-frozen parameters of a [`ParamGroups`].
pub struct Trainable<'a>(&'a ParamGroups);

impl Module for Trainable<'_> {
    fn named_params(&self) -> Vec<(String, Param)> {
        self.0.trainable_params().map(|(name, param, _)| (name.to_string(), param.clone())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{Embedding, LayerNorm, LayerNormConfig, Linear, MultiHeadRmsNorm, VarBuilder};
    use crate::optim::{AdamW, AdamWConfig, Optimizer, Sgd, SgdConfig};
    use crate::tensor::Tensor;

    /// `emb.weight [6, 4]`, `proj.weight [4, 4]`, `proj.bias [4]`, `norm.weight/bias [4]`,
    /// `q_rms_norm.gamma [2, 2]`, `head.weight [1, 4]`, `head.bias [1]`.
    fn model() -> Vec<(String, Param)> {
        let vb = VarBuilder::seeded(5);
        Embedding::new(&vb.pp("emb"), 6, 4).unwrap();
        Linear::new(&vb.pp("proj"), 4, 4).unwrap();
        LayerNorm::new(&vb.pp("norm"), 4, LayerNormConfig::affine(1e-5)).unwrap();
        MultiHeadRmsNorm::new(&vb.pp("q_rms_norm"), 2, 2).unwrap();
        Linear::new(&vb.pp("head"), 4, 1).unwrap();
        vb.params().named_params()
    }

    /// Gives every parameter the gradient 1 (or 0 with `zero`) in every element.
    fn set_grads(params: &[(String, Param)], value: f32) {
        for (_, p) in params {
            p.zero_grad();
            let x = p.get();
            x.mul(&Tensor::full(x.shape(), value)).unwrap().sum_all().backward().unwrap();
        }
    }

    fn values(params: &[(String, Param)]) -> Vec<Vec<f32>> {
        params.iter().map(|(_, p)| p.get().to_vec()).collect()
    }

    #[test]
    fn globs_match_whole_names_by_segment() {
        let m = |p: &str, n: &str| glob_match(p.as_bytes(), n.as_bytes());
        assert!(m("blocks.*.attn.**", "blocks.3.attn.to_qkv.weight"));
        assert!(!m("blocks.*.attn.**", "blocks.3.mlp.attn.weight"));
        assert!(m("*.bias", "head.bias") && !m("*.bias", "blocks.0.bias"));
        assert!(m("**.bias", "blocks.0.bias") && m("**bias", "bias"));
        assert!(m("norm*.weight", "norm1.weight") && !m("norm*.weight", "norm.1.weight"));
        assert!(!m("head", "head.weight") && m("head.weight", "head.weight"));
    }

    #[test]
    fn the_default_rule_exempts_biases_norms_and_embeddings() {
        let groups = ParamGroups::new(model(), &[GroupRule::no_decay()]).unwrap();
        assert_eq!(
            groups.members("no_decay"),
            ["emb.weight", "proj.bias", "norm.weight", "norm.bias", "q_rms_norm.gamma", "head.bias"]
        );
        assert_eq!(groups.members(DEFAULT_GROUP), ["proj.weight", "head.weight"]);
        assert!(!is_bias_norm_or_embedding("t_embedder.mlp.0.weight", &[8, 8]));
        assert!(is_bias_norm_or_embedding("blocks.0.attn.k_rms_norm.gamma", &[4, 16]));
    }

    /// With zero gradients an AdamW step only decays: decayed weights shrink by exactly `1 - lr wd`,
    /// the no-decay group keeps its bits, a frozen group neither changes nor gets state.
    #[test]
    fn decay_applies_only_where_configured_and_frozen_groups_never_step() {
        let params = model();
        let rules = [GroupRule::glob("frozen_head", "head.*").frozen(), GroupRule::no_decay()];
        let groups = ParamGroups::new(params.clone(), &rules).unwrap();
        let before = values(&params);
        set_grads(&params, 0.0);
        let mut opt = AdamW::new(AdamWConfig { weight_decay: 0.5, ..Default::default() });
        opt.set_lr(0.1);
        Optimizer::step(&mut opt, &groups);
        for ((name, _), (old, new)) in params.iter().zip(before.iter().zip(values(&params))) {
            let want: Vec<f32> = match name.as_str() {
                "proj.weight" => old.iter().map(|w| w * (1.0 - 0.1 * 0.5)).collect(),
                _ => old.clone(),
            };
            assert_eq!(new, want, "{name}");
        }
        assert!(!opt.state.contains_key("head.weight") && !opt.state.contains_key("head.bias"));
        assert_eq!(opt.state.len(), params.len() - 2);
        assert_eq!(groups.trainable().named_params().len(), params.len() - 2);
    }

    /// Adam's first step moves each weight by `lr` (m_hat / sqrt(v_hat) = 1 for a gradient of 1), so a
    /// group's `lr_scale` shows as the size of its first move.
    #[test]
    fn per_group_learning_rates_scale_the_step() {
        let params = model();
        let rules = [
            GroupRule::glob("slow", "proj.**").lr_scale(0.25),
            GroupRule::glob("fast", "head.*").lr_scale(2.0),
        ];
        let groups = ParamGroups::new(params.clone(), &rules).unwrap();
        let before = values(&params);
        set_grads(&params, 1.0);
        let mut opt = AdamW::new(AdamWConfig { weight_decay: 0.0, ..Default::default() });
        opt.set_lr(0.01);
        Optimizer::step(&mut opt, &groups);
        for ((name, _), (old, new)) in params.iter().zip(before.iter().zip(values(&params))) {
            let scale = if name.starts_with("proj.") {
                0.25
            } else if name.starts_with("head.") {
                2.0
            } else {
                1.0
            };
            for (o, n) in old.iter().zip(&new) {
                assert!(((o - n) - 0.01 * scale).abs() < 1e-6, "{name}: {o} -> {n}");
            }
        }
    }

    #[test]
    fn bad_rules_are_errors() {
        let typo = ParamGroups::new(model(), &[GroupRule::glob("encoder", "encoder.**")]);
        assert!(matches!(typo, Err(GroupError::Unmatched(g)) if g == "encoder"));
        let twice = [GroupRule::glob("a", "head.*"), GroupRule::glob("a", "proj.*")];
        assert!(matches!(ParamGroups::new(model(), &twice), Err(GroupError::DuplicateGroup(_))));
        let negative = [GroupRule::glob("a", "head.*").lr_scale(-1.0)];
        assert!(ParamGroups::new(model(), &negative).err().unwrap().to_string().contains("`a`"));
        let mut doubled = model();
        doubled.push(doubled[0].clone());
        assert!(matches!(ParamGroups::new(doubled, &[]), Err(GroupError::DuplicateParam(_))));
        let only_big = GroupRule::predicate("big", |_, shape| shape.iter().product::<usize>() >= 16);
        let groups = ParamGroups::new(model(), &[only_big]).unwrap();
        assert_eq!(groups.members("big"), ["emb.weight", "proj.weight"]);
    }

    /// PyTorch SGD, momentum 0.9, weight decay 0.1, lr 0.5, gradient 1 on a weight of 2:
    /// g = 1.2, b = 1.2, p = 2 - 0.6 = 1.4; then g = 1.14, b = 0.9 * 1.2 + 1.14 = 2.22, p = 0.29.
    #[test]
    fn sgd_with_momentum_matches_hand_computation_and_round_trips_its_state() {
        let w = Param::new(Tensor::from_vec(vec![2.0], &[1]).unwrap());
        let groups = ParamGroups::single(vec![("w".to_string(), w.clone())]);
        let mut opt = Sgd::new(SgdConfig { momentum: 0.9, weight_decay: 0.1 }, 0.5);
        for want in [1.4f32, 0.29] {
            set_grads(&[("w".to_string(), w.clone())], 1.0);
            opt.step(&groups);
            assert!((w.get().item().unwrap() - want).abs() < 1e-6, "{} vs {want}", w.get().item().unwrap());
        }
        let mut copy = Sgd::new(SgdConfig { momentum: 0.0, weight_decay: 0.0 }, 1.0);
        copy.load_state(opt.save_state()).unwrap();
        assert_eq!(copy, opt);
        let mut adam = AdamW::new(AdamWConfig::default());
        let err = adam.load_state(opt.save_state()).unwrap_err().to_string();
        assert_eq!(err, "optimizer state of `sgd`, this optimizer is `adamw`");
    }
}
