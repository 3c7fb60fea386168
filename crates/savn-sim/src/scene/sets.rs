//! Named scene sets with disjoint train / val / test scenes.

use serde::{Deserialize, Serialize};

use super::generate::{generate, LayoutKind};
use super::Scene;
use crate::error::{Result, SimError};

/// Which scenes a run uses: a procedural set from a seed (default 9 / 4 / 5 scenes as in the
/// report's Replica protocol).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSetConfig {
    /// Set name; "procedural" is the built-in generator.
    pub name: String,
    pub seed: u64,
    pub train: usize,
    pub val: usize,
    pub test: usize,
    /// Layout kinds the scenes cycle through (`apartment`, `office`, `hotel`, `room`); empty
    /// means the default Replica-like cycle (apartment, office, apartment, hotel, apartment, room).
    pub kinds: Vec<String>,
    /// Distributed training: the train split keeps the scenes k (counted within the split) with
    /// k % num_shards == shard, so each rank trains on its own scenes; val and test are never
    /// sharded. 1 = no sharding. Scene ids and geometry do not depend on the shard.
    pub num_shards: usize,
    pub shard: usize,
}

impl Default for SceneSetConfig {
    fn default() -> Self {
        SceneSetConfig {
            name: "procedural".into(),
            seed: 0,
            train: 9,
            val: 4,
            test: 5,
            kinds: Vec::new(),
            num_shards: 1,
            shard: 0,
        }
    }
}

/// Layout kinds in the order scenes cycle through them (like Replica: mostly apartments,
/// some offices, a hotel room, single rooms).
const KIND_CYCLE: [LayoutKind; 6] = [
    LayoutKind::Apartment,
    LayoutKind::Office,
    LayoutKind::Apartment,
    LayoutKind::Hotel,
    LayoutKind::Apartment,
    LayoutKind::Room,
];

impl SceneSetConfig {
    pub fn check(&self) -> Result<()> {
        if self.name != "procedural" {
            return Err(SimError::config(
                "scenes.name",
                format!("expected `procedural`, got `{}`", self.name),
            ));
        }
        for (i, k) in self.kinds.iter().enumerate() {
            if LayoutKind::parse(k).is_none() {
                return Err(SimError::config(
                    format!("scenes.kinds[{i}]"),
                    format!("expected apartment, office, hotel or room, got `{k}`"),
                ));
            }
        }
        for (k, v) in [
            ("scenes.train", self.train),
            ("scenes.val", self.val),
            ("scenes.test", self.test),
        ] {
            if v > 1000 {
                return Err(SimError::config(
                    k,
                    format!("expected at most 1000 scenes, got {v}"),
                ));
            }
        }
        if self.num_shards == 0 || self.num_shards > self.train.max(1) {
            return Err(SimError::config(
                "scenes.num_shards",
                format!(
                    "expected 1..={} (at most one shard per train scene), got {}",
                    self.train.max(1),
                    self.num_shards
                ),
            ));
        }
        if self.shard >= self.num_shards {
            return Err(SimError::config(
                "scenes.shard",
                format!(
                    "expected < scenes.num_shards ({}), got {}",
                    self.num_shards, self.shard
                ),
            ));
        }
        Ok(())
    }

    /// The layout kind of the scene with global index `i`.
    fn kind(&self, i: usize) -> LayoutKind {
        if self.kinds.is_empty() {
            return KIND_CYCLE[i % KIND_CYCLE.len()];
        }
        // Checked in `check`; an unknown name falls back to the default cycle.
        LayoutKind::parse(&self.kinds[i % self.kinds.len()])
            .unwrap_or(KIND_CYCLE[i % KIND_CYCLE.len()])
    }

    /// (global scene index, scene id) of every scene of `split`; indices are disjoint across splits.
    pub fn split_ids(&self, split: &str) -> Result<Vec<(usize, String)>> {
        let (lo, n) = match split {
            "train" => (0, self.train),
            "val" => (self.train, self.val),
            "test" => (self.train + self.val, self.test),
            other => {
                return Err(SimError::config(
                    "split",
                    format!("expected train, val or test, got `{other}`"),
                ))
            }
        };
        let shards = if split == "train" {
            self.num_shards.max(1)
        } else {
            1
        };
        Ok((lo..lo + n)
            .filter(|i| (i - lo) % shards == self.shard % shards)
            .map(|i| {
                (
                    i,
                    format!("{}-{split}-{i:02}-{}", self.name, self.kind(i).name()),
                )
            })
            .collect())
    }

    /// Generates the scenes of `split`.
    pub fn build(&self, split: &str) -> Result<Vec<Scene>> {
        self.check()?;
        self.split_ids(split)?
            .into_iter()
            .map(|(i, _)| self.build_one(i))
            .collect()
    }

    /// Generates the scene with global index `i` (train scenes first, then val, then test).
    pub fn build_one(&self, i: usize) -> Result<Scene> {
        let split = if i < self.train {
            "train"
        } else if i < self.train + self.val {
            "val"
        } else {
            "test"
        };
        let kind = self.kind(i);
        let id = format!("{}-{split}-{i:02}-{}", self.name, kind.name());
        generate(
            kind,
            crate::util::splitmix(self.seed ^ ((i as u64) << 20)),
            &id,
        )
    }
}
