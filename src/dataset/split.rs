//! The train / val / test split of source assets, by a stable hash of each asset's source group.
//!
//! Rule (written down here, applied by `rigel dataset build`, reported in every manifest row):
//! 1. Group: assets that share a source body or rig template form one group, so a test asset never
//!    shares one with training. A manifest row's `source` and `family` name it: the MakeHuman bodies
//!    (`source` `mpfb`) share one topology and weight map, and 0 A.D. assets sharing a skeleton definition
//!    (`family`, e.g. `biped.xml`: clothing variants of one body) share a rig template, so the group is
//!    `source/family`. An asset without a family (a user's folder, a synthetic creature, whose seed makes
//!    it its own source) is its own group.
//! 2. A group holding more than a tenth of all source assets always trains: one correlated family would
//!    otherwise dominate a test set (the shared data's 54 MakeHuman bodies and 34 0 A.D. humans).
//! 3. Every other group falls by `fnv1a(group) % 100`: below [`TEST_PERCENT`] test, below
//!    `TEST_PERCENT + VAL_PERCENT` val, else train. The hash is stable across platforms and releases, so
//!    adding assets never moves an existing one between splits (except through rule 2).

use crate::fs::fnv1a;

/// Percent of the hash range that goes to test.
pub const TEST_PERCENT: u64 = 15;
/// Percent of the hash range that goes to validation.
pub const VAL_PERCENT: u64 = 10;

/// Where a source asset's records go.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// The source group of an asset (rule 1): `source/family` when the asset has a family, else its id.
pub fn source_group(id: &str, source: Option<&str>, family: Option<&str>) -> String {
    match (source, family) {
        (Some(source), Some(family)) => format!("{source}/{family}"),
        _ => id.to_string(),
    }
}

/// The split of a group of `group_size` assets among `total` (rules 2 and 3).
pub fn split_of(group: &str, group_size: usize, total: usize) -> Split {
    if group_size * 10 > total {
        return Split::Train;
    }
    match fnv1a(group.bytes()) % 100 {
        h if h < TEST_PERCENT => Split::Test,
        h if h < TEST_PERCENT + VAL_PERCENT => Split::Val,
        _ => Split::Train,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_bodies_and_rig_templates_form_one_group() {
        assert_eq!(
            source_group("mpfb/male_young", Some("mpfb"), Some("mpfb_game_engine")),
            "mpfb/mpfb_game_engine"
        );
        assert_eq!(
            source_group("0ad/a", Some("0ad"), Some("biped.xml")),
            source_group("0ad/b", Some("0ad"), Some("biped.xml"))
        );
        assert_eq!(source_group("synth/bird/3", Some("synth"), None), "synth/bird/3");
    }

    #[test]
    fn large_groups_train_and_the_rest_split_by_hash_in_stated_proportions() {
        assert_eq!(split_of("mpfb/mpfb_game_engine", 54, 157), Split::Train);
        let groups: Vec<String> = (0..4000).map(|i| format!("synth/quadruped/{i}")).collect();
        let count = |s| groups.iter().filter(|g| split_of(g, 1, 157) == s).count() as f64 / 4000.0;
        assert!((count(Split::Test) - 0.15).abs() < 0.02, "test {}", count(Split::Test));
        assert!((count(Split::Val) - 0.10).abs() < 0.02, "val {}", count(Split::Val));
        // Stable: the split of a group is a pure function of its name.
        assert_eq!(split_of("0ad/horse.xml", 8, 157), split_of("0ad/horse.xml", 8, 200));
    }
}
