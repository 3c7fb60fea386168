//! Named scene sets with disjoint train / val / test scenes: procedural ones generated from a
//! seed, or scene JSON files (docs/scene-format.md) listed per split.

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::generate::{generate, LayoutKind};
use super::Scene;
use crate::error::{Result, SimError};

/// The scenes of one split: how many procedural scenes (`scenes.name: procedural`) or which
/// scene files (`scenes.name: files`), in order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SplitScenes {
    Count(usize),
    Files(Vec<String>),
}

impl SplitScenes {
    /// Number of scenes in the split.
    pub fn len(&self) -> usize {
        match self {
            SplitScenes::Count(n) => *n,
            SplitScenes::Files(f) => f.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl From<usize> for SplitScenes {
    fn from(n: usize) -> Self {
        SplitScenes::Count(n)
    }
}

impl Serialize for SplitScenes {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            SplitScenes::Count(n) => s.serialize_u64(*n as u64),
            SplitScenes::Files(f) => f.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for SplitScenes {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = SplitScenes;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "a scene count (scenes.name: procedural) or a list of scene file paths \
                     (scenes.name: files)",
                )
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<Self::Value, E> {
                usize::try_from(v)
                    .map(SplitScenes::Count)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> std::result::Result<Self::Value, A::Error> {
                let mut files = Vec::new();
                while let Some(f) = seq.next_element::<String>()? {
                    files.push(f);
                }
                Ok(SplitScenes::Files(files))
            }
        }
        d.deserialize_any(V)
    }
}

/// Which scenes a run uses: a procedural set from a seed (default 9 / 4 / 5 scenes as in the
/// report's Replica protocol), or scene files (`name: files`, each split a list of paths).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSetConfig {
    /// Set name: "procedural" (the built-in generator) or "files" (scene JSON files).
    pub name: String,
    /// Procedural scenes only: the generator's seed.
    pub seed: u64,
    /// The scenes of each split: a count (procedural) or a list of scene file paths (files;
    /// a relative path is relative to the process's working directory here, `savn.config`
    /// makes a config file's paths absolute and expands globs before they reach the core).
    pub train: SplitScenes,
    pub val: SplitScenes,
    pub test: SplitScenes,
    /// Procedural scenes only: layout kinds the scenes cycle through (`apartment`, `office`,
    /// `hotel`, `room`); empty means the default Replica-like cycle (apartment, office,
    /// apartment, hotel, apartment, room).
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
            train: SplitScenes::Count(9),
            val: SplitScenes::Count(4),
            test: SplitScenes::Count(5),
            kinds: Vec::new(),
            num_shards: 1,
            shard: 0,
        }
    }
}

/// The splits in the order of their global scene indices.
const SPLITS: [&str; 3] = ["train", "val", "test"];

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
    /// Whether the scenes come from files (`name: files`).
    pub fn is_files(&self) -> bool {
        self.name == "files"
    }

    fn split(&self, split: &str) -> Result<&SplitScenes> {
        match split {
            "train" => Ok(&self.train),
            "val" => Ok(&self.val),
            "test" => Ok(&self.test),
            other => Err(SimError::config(
                "split",
                format!("expected train, val or test, got `{other}`"),
            )),
        }
    }

    /// Checks the set's shape without reading any file (`load_files` reads them).
    pub fn check(&self) -> Result<()> {
        match self.name.as_str() {
            "procedural" => self.check_procedural()?,
            "files" => self.check_files()?,
            other => {
                return Err(SimError::config(
                    "scenes.name",
                    format!("expected `procedural` or `files`, got `{other}`"),
                ))
            }
        }
        let train = self.train.len();
        if self.num_shards == 0 || self.num_shards > train.max(1) {
            return Err(SimError::config(
                "scenes.num_shards",
                format!(
                    "expected 1..={} (at most one shard per train scene), got {}",
                    train.max(1),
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

    fn check_procedural(&self) -> Result<()> {
        for (i, k) in self.kinds.iter().enumerate() {
            if LayoutKind::parse(k).is_none() {
                return Err(SimError::config(
                    format!("scenes.kinds[{i}]"),
                    format!("expected apartment, office, hotel or room, got `{k}`"),
                ));
            }
        }
        for split in SPLITS {
            match self.split(split)? {
                SplitScenes::Count(v) if *v > 1000 => {
                    return Err(SimError::config(
                        format!("scenes.{split}"),
                        format!("expected at most 1000 scenes, got {v}"),
                    ))
                }
                SplitScenes::Count(_) => {}
                SplitScenes::Files(_) => {
                    return Err(SimError::config(
                        format!("scenes.{split}"),
                        "a list of scene files needs scenes.name: files (procedural scenes \
                         take a count)",
                    ))
                }
            }
        }
        Ok(())
    }

    fn check_files(&self) -> Result<()> {
        if !self.kinds.is_empty() {
            return Err(SimError::config(
                "scenes.kinds",
                "only procedural scenes have layout kinds; expected [] with scenes.name: files",
            ));
        }
        if self.seed != 0 {
            return Err(SimError::config(
                "scenes.seed",
                format!(
                    "only procedural scenes have a seed; expected 0 with scenes.name: files, got {}",
                    self.seed
                ),
            ));
        }
        let mut seen: std::collections::HashMap<&str, String> = Default::default();
        for split in SPLITS {
            let files = match self.split(split)? {
                SplitScenes::Files(f) => f,
                SplitScenes::Count(n) => {
                    return Err(SimError::config(
                        format!("scenes.{split}"),
                        format!(
                            "expected a list of scene files with scenes.name: files, got the \
                             count {n} (every split, train, val and test, lists its files)"
                        ),
                    ))
                }
            };
            if files.is_empty() {
                return Err(SimError::config(
                    format!("scenes.{split}"),
                    "expected at least one scene file, got an empty list",
                ));
            }
            if files.len() > 1000 {
                return Err(SimError::config(
                    format!("scenes.{split}"),
                    format!("expected at most 1000 scene files, got {}", files.len()),
                ));
            }
            for (k, f) in files.iter().enumerate() {
                let field = format!("scenes.{split}[{k}]");
                if f.trim().is_empty() {
                    return Err(SimError::config(
                        field,
                        "expected a scene file path, got ``",
                    ));
                }
                if let Some(other) = seen.insert(f.as_str(), field.clone()) {
                    return Err(SimError::config(
                        field,
                        format!(
                            "{f} is listed twice (also as {other}); a scene belongs to one split, once"
                        ),
                    ));
                }
            }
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

    /// The global scene indices of `split` (train scenes first, then val, then test), its
    /// train shard only; disjoint across splits.
    pub fn split_indices(&self, split: &str) -> Result<Vec<usize>> {
        let n = self.split(split)?.len();
        let lo = match split {
            "train" => 0,
            "val" => self.train.len(),
            _ => self.train.len() + self.val.len(),
        };
        let shards = if split == "train" {
            self.num_shards.max(1)
        } else {
            1
        };
        Ok((lo..lo + n)
            .filter(|i| (i - lo) % shards == self.shard % shards)
            .collect())
    }

    /// (split, index within it) of the scene with global index `i`.
    fn locate(&self, i: usize) -> (&'static str, usize) {
        let (t, v) = (self.train.len(), self.val.len());
        if i < t {
            ("train", i)
        } else if i < t + v {
            ("val", i - t)
        } else {
            ("test", i - t - v)
        }
    }

    /// (global scene index, label) of every scene of `split`: the scene id of a procedural
    /// scene, the file path of a scene file (its id is in the file).
    pub fn split_ids(&self, split: &str) -> Result<Vec<(usize, String)>> {
        Ok(self
            .split_indices(split)?
            .into_iter()
            .map(|i| {
                let label = match (self.split(self.locate(i).0), self.locate(i).1) {
                    (Ok(SplitScenes::Files(f)), k) => f[k].clone(),
                    _ => self.procedural_id(i),
                };
                (i, label)
            })
            .collect())
    }

    fn procedural_id(&self, i: usize) -> String {
        let (split, _) = self.locate(i);
        format!("{}-{split}-{i:02}-{}", self.name, self.kind(i).name())
    }

    /// The scenes of `split` (its train shard only): generated, or read from their files
    /// (every file of every split is read and checked, see `load_files`).
    pub fn build(&self, split: &str) -> Result<Vec<Scene>> {
        self.check()?;
        let idx = self.split_indices(split)?;
        if self.is_files() {
            let mut all: Vec<Option<Scene>> = self.load_files()?.into_iter().map(Some).collect();
            return idx
                .into_iter()
                .map(|i| {
                    all.get_mut(i).and_then(Option::take).ok_or_else(|| {
                        SimError::Internal(format!("scene index {i} outside the set"))
                    })
                })
                .collect();
        }
        let out: Vec<Result<Scene>> = idx.into_par_iter().map(|i| self.build_one(i)).collect();
        out.into_iter().collect()
    }

    /// Generates the procedural scene with global index `i` (train scenes first, then val,
    /// then test).
    pub fn build_one(&self, i: usize) -> Result<Scene> {
        if self.is_files() {
            return Err(SimError::config(
                "scenes.name",
                "build_one generates procedural scenes; scene files are read by load_files",
            ));
        }
        let id = self.procedural_id(i);
        generate(
            self.kind(i),
            crate::util::splitmix(self.seed ^ ((i as u64) << 20)),
            &id,
        )
    }

    /// Reads and validates every scene file of every split (in parallel), in global index
    /// order. An unreadable or invalid file is an error naming its field
    /// (`scenes.val[2]`) and its path; so is a scene whose id or geometry another file of the
    /// set already has (ids name scenes in datasets and bakes; a scene in two splits would
    /// leak training scenes into evaluation).
    pub fn load_files(&self) -> Result<Vec<Scene>> {
        self.check()?;
        let mut entries = Vec::new();
        for split in SPLITS {
            if let SplitScenes::Files(files) = self.split(split)? {
                for (k, f) in files.iter().enumerate() {
                    entries.push((format!("scenes.{split}[{k}]"), f.as_str()));
                }
            }
        }
        let loaded: Vec<Result<Scene>> = entries
            .par_iter()
            .map(|(field, f)| {
                Scene::load(Path::new(f)).map_err(|e| {
                    let why = match e {
                        SimError::Io { source, .. } => format!("{f}: {source}"),
                        other => other.to_string(),
                    };
                    SimError::config(field.clone(), why)
                })
            })
            .collect();
        let scenes: Vec<Scene> = loaded.into_iter().collect::<Result<_>>()?;
        let mut ids: std::collections::HashMap<&str, usize> = Default::default();
        let mut shapes: std::collections::HashMap<String, usize> = Default::default();
        for (k, s) in scenes.iter().enumerate() {
            let (field, file) = &entries[k];
            if let Some(&j) = ids.get(s.id.as_str()) {
                return Err(SimError::config(
                    field.clone(),
                    format!(
                        "{file}: scene id `{}` is also the id of {} ({}); scene ids must be \
                         unique in a set (datasets and bakes name scenes by id)",
                        s.id, entries[j].0, entries[j].1
                    ),
                ));
            }
            ids.insert(s.id.as_str(), k);
            let mut anon = s.clone();
            anon.id.clear();
            if let Some(&j) = shapes.get(&anon.to_json()) {
                return Err(SimError::config(
                    field.clone(),
                    format!(
                        "{file}: the same scene as {} ({}) under another id; a scene belongs \
                         to one split, once",
                        entries[j].0, entries[j].1
                    ),
                ));
            }
            shapes.insert(anon.to_json(), k);
        }
        Ok(scenes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn files(train: &[&str], val: &[&str], test: &[&str]) -> SceneSetConfig {
        let l = |v: &[&str]| SplitScenes::Files(v.iter().map(|s| s.to_string()).collect());
        SceneSetConfig {
            name: "files".into(),
            train: l(train),
            val: l(val),
            test: l(test),
            ..SceneSetConfig::default()
        }
    }

    #[test]
    fn split_scenes_read_a_count_or_a_list_and_write_them_back() {
        let c: SceneSetConfig = serde_json::from_str(
            r#"{"name": "files", "train": ["a", "b"], "val": ["c"], "test": ["d"]}"#,
        )
        .unwrap();
        assert_eq!(c, files(&["a", "b"], &["c"], &["d"]));
        let back: SceneSetConfig =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let p: SceneSetConfig = serde_json::from_str(r#"{"train": 3}"#).unwrap();
        assert_eq!(p.train, SplitScenes::Count(3));
        for bad in [
            r#"{"train": -1}"#,
            r#"{"train": "a"}"#,
            r#"{"train": [1]}"#,
            r#"{"train": 1.5}"#,
        ] {
            assert!(
                serde_json::from_str::<SceneSetConfig>(bad).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn file_sets_index_splits_in_order_and_shard_the_train_files() {
        let mut c = files(&["a", "b", "c"], &["d"], &["e", "f"]);
        c.check().unwrap();
        assert_eq!(c.split_indices("val").unwrap(), vec![3]);
        assert_eq!(c.split_indices("test").unwrap(), vec![4, 5]);
        assert_eq!(c.split_ids("test").unwrap()[1], (5, "f".to_string()));
        c.num_shards = 2;
        c.shard = 1;
        c.check().unwrap();
        assert_eq!(c.split_indices("train").unwrap(), vec![1]);
        assert_eq!(c.split_indices("test").unwrap(), vec![4, 5]);
    }

    #[test]
    fn file_set_shapes_are_checked_before_any_file_is_read() {
        let field = |c: SceneSetConfig| match c.check() {
            Err(SimError::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        };
        assert_eq!(field(files(&["a"], &[], &["b"])), "scenes.val");
        assert_eq!(field(files(&["a"], &["b"], &["a"])), "scenes.test[0]");
        assert_eq!(field(files(&["a", ""], &["b"], &["c"])), "scenes.train[1]");
        let mut c = files(&["a"], &["b"], &["c"]);
        c.test = SplitScenes::Count(5);
        assert_eq!(field(c), "scenes.test");
        let p = SceneSetConfig {
            val: SplitScenes::Files(vec!["x".into()]),
            ..SceneSetConfig::default()
        };
        assert_eq!(field(p), "scenes.val");
        // A missing file is named by its entry when the files are read.
        match files(&["/nonexistent/a.json"], &["b"], &["c"]).load_files() {
            Err(SimError::Config { field, reason }) => {
                assert_eq!(field, "scenes.train[0]");
                assert!(reason.contains("/nonexistent/a.json"), "{reason}");
            }
            other => panic!("expected a config error, got {other:?}"),
        }
    }
}
