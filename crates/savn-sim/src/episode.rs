//! Multi-source episodes: sampling under the minimum-spacing rule, and gzip JSON datasets.

use std::io::{Read, Write};
use std::path::Path;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::nav::{NavGraph, Pose};
use crate::scene::geom;
use crate::util::{rng_from, write_atomic};

/// One sound source of an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    pub node: u32,
    /// Position in metres (x, y on the node, z = source height).
    pub position: [f64; 3],
    /// Class id (index into the sound bank's class list).
    pub class_id: u32,
    /// Clip id (index into the sound bank's clips).
    pub clip_id: u32,
}

/// One navigation episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episode {
    pub episode_id: u64,
    pub scene_id: String,
    pub start: Pose,
    pub sources: Vec<Source>,
    /// Index into `sources` of the one the agent must reach.
    pub target: u32,
    /// Geodesic distance from the start node to the target node (metres).
    pub geodesic_distance: f64,
    /// Minimum number of actions from the start pose to the target, Stop included.
    pub optimal_actions: u32,
}

impl Source {
    /// A source on graph node `node` at `height` metres above the floor.
    pub fn on_node(
        graph: &NavGraph,
        node: u32,
        height: f64,
        class_id: u32,
        clip_id: u32,
    ) -> Source {
        let p = graph.position(node);
        Source {
            node,
            position: [p[0], p[1], height],
            class_id,
            clip_id,
        }
    }
}

impl Episode {
    pub fn target_source(&self) -> &Source {
        &self.sources[self.target as usize]
    }

    /// Checks the episode's nodes, heading and target index against `graph`.
    pub fn validate(&self, graph: &NavGraph) -> Result<()> {
        graph.check_node(self.start.node, "episode.start.node")?;
        if self.start.heading > 3 {
            return Err(SimError::argument(
                "episode.start.heading",
                format!("expected 0..=3, got {}", self.start.heading),
            ));
        }
        for s in &self.sources {
            graph.check_node(s.node, "episode.sources.node")?;
        }
        if self.target as usize >= self.sources.len() {
            return Err(SimError::argument(
                "episode.target",
                format!(
                    "expected an index < {} sources, got {}",
                    self.sources.len(),
                    self.target
                ),
            ));
        }
        Ok(())
    }
}

/// Episode sampling parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Number of sources per episode (each of a distinct class).
    pub num_sources: u32,
    /// Minimum Euclidean distance between every pair of sources and between the start and
    /// every source (metres).
    pub min_spacing: f64,
    /// Height of the sources above the floor (metres).
    pub source_height: f64,
    /// Minimum geodesic start-target distance (metres).
    pub min_geodesic: f64,
    /// Placement attempts per episode before the scene is declared infeasible.
    pub max_attempts: u32,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            num_sources: 2,
            min_spacing: 1.5,
            source_height: 1.5,
            min_geodesic: 1.5,
            max_attempts: 2000,
        }
    }
}

impl EpisodeConfig {
    /// Every check, the number of sources against the bank's classes included.
    pub fn check(&self, num_classes: usize) -> Result<()> {
        if self.num_sources == 0 || self.num_sources as usize > num_classes {
            return Err(SimError::config(
                "episode.num_sources",
                format!(
                    "expected 1..={num_classes} (at most one source per class), got {}",
                    self.num_sources
                ),
            ));
        }
        self.check_fields()
    }

    /// The checks that need no sound bank (run with the rest of the env config's).
    pub fn check_fields(&self) -> Result<()> {
        if self.num_sources == 0 {
            return Err(SimError::config(
                "episode.num_sources",
                "expected at least 1",
            ));
        }
        if !(self.min_spacing.is_finite() && self.min_spacing >= 0.0) {
            return Err(SimError::config(
                "episode.min_spacing",
                format!("expected metres >= 0, got {}", self.min_spacing),
            ));
        }
        if !(self.source_height.is_finite() && self.source_height >= 0.0) {
            return Err(SimError::config(
                "episode.source_height",
                format!("expected metres >= 0, got {}", self.source_height),
            ));
        }
        if !(self.min_geodesic.is_finite() && self.min_geodesic >= 0.0) {
            return Err(SimError::config(
                "episode.min_geodesic",
                format!("expected metres >= 0, got {}", self.min_geodesic),
            ));
        }
        if self.max_attempts == 0 {
            return Err(SimError::config(
                "episode.max_attempts",
                "expected at least 1",
            ));
        }
        Ok(())
    }
}

/// The clips available to episodes: for each class id, the clip ids of the split.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClipPool {
    pub by_class: Vec<Vec<u32>>,
}

impl ClipPool {
    /// `num_classes` classes with `per_class` consecutive clip ids each (class c owns
    /// c*per_class .. (c+1)*per_class): a stand-in pool for tests and benches.
    pub fn uniform(num_classes: u32, per_class: u32) -> ClipPool {
        ClipPool {
            by_class: (0..num_classes)
                .map(|c| (c * per_class..(c + 1) * per_class).collect())
                .collect(),
        }
    }
    /// From per-clip class ids, keeping clips whose `keep` flag is set.
    pub fn from_labels(class_of_clip: &[u32], keep: &[bool], num_classes: usize) -> ClipPool {
        let mut by_class = vec![Vec::new(); num_classes];
        for (i, (&c, &k)) in class_of_clip.iter().zip(keep).enumerate() {
            if k && (c as usize) < num_classes {
                by_class[c as usize].push(i as u32);
            }
        }
        ClipPool { by_class }
    }
    /// Class ids with at least one clip.
    pub fn usable_classes(&self) -> Vec<u32> {
        (0..self.by_class.len() as u32)
            .filter(|&c| !self.by_class[c as usize].is_empty())
            .collect()
    }
}

/// Samples episode `index` of `scene_id` deterministically from (seed, scene, index).
pub fn sample_episode(
    graph: &NavGraph,
    scene_id: &str,
    scene_index: u64,
    seed: u64,
    index: u64,
    cfg: &EpisodeConfig,
    clips: &ClipPool,
) -> Result<Episode> {
    let classes = clips.usable_classes();
    cfg.check(classes.len())?;
    let k = cfg.num_sources as usize;
    let mut rng = rng_from(&[seed, crate::util::hash_str(scene_id), index]);
    let n = graph.num_nodes() as u32;
    let spacing2 = cfg.min_spacing * cfg.min_spacing;
    for _ in 0..cfg.max_attempts {
        // Distinct classes by a partial Fisher-Yates shuffle.
        let mut cls = classes.clone();
        for i in 0..k {
            let j = rng.random_range(i..cls.len());
            cls.swap(i, j);
        }
        let start = rng.random_range(0..n);
        let mut nodes: Vec<u32> = Vec::with_capacity(k);
        let mut ok = true;
        for _ in 0..k {
            let cand = rng.random_range(0..n);
            let p = graph.position(cand);
            let far = |q: u32| {
                let d = geom::sub(p, graph.position(q));
                geom::dot(d, d) >= spacing2
            };
            if !far(start) || !nodes.iter().all(|&q| far(q)) {
                ok = false;
                break;
            }
            nodes.push(cand);
        }
        if !ok {
            continue;
        }
        let target = rng.random_range(0..k as u32);
        let goal = nodes[target as usize];
        let hops = graph.hops_from(goal)[start as usize];
        if hops == u32::MAX {
            continue;
        }
        let geodesic = f64::from(hops) * graph.grid_size();
        if geodesic < cfg.min_geodesic {
            continue;
        }
        let heading = rng.random_range(0..4u8);
        let start_pose = Pose {
            node: start,
            heading,
        };
        let optimal = graph
            .optimal_actions(start_pose, goal)
            .ok_or_else(|| SimError::Internal("reachable goal without an action path".into()))?;
        let sources = nodes
            .iter()
            .zip(&cls)
            .map(|(&node, &class_id)| {
                let pool = &clips.by_class[class_id as usize];
                let clip = pool[rng.random_range(0..pool.len())];
                Source::on_node(graph, node, cfg.source_height, class_id, clip)
            })
            .collect();
        return Ok(Episode {
            episode_id: scene_index << 32 | index,
            scene_id: scene_id.to_string(),
            start: start_pose,
            sources,
            target,
            geodesic_distance: geodesic,
            optimal_actions: optimal,
        });
    }
    Err(SimError::Infeasible {
        scene: scene_id.to_string(),
        reason: format!(
            "could not place {k} sources {} m apart from each other and from the start (target at >= {} m geodesic) \
             in {} attempts on {n} nodes; lower episode.num_sources / episode.min_spacing or use a larger scene",
            cfg.min_spacing, cfg.min_geodesic, cfg.max_attempts
        ),
    })
}

/// An episode dataset as stored on disk (gzip JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dataset {
    pub version: u32,
    /// The scene set the episodes refer to (name and seed).
    pub scene_set: String,
    pub scene_seed: u64,
    pub split: String,
    /// Sound bank identifier and split the clip ids come from.
    pub sound_bank: String,
    pub sound_split: String,
    pub seed: u64,
    pub num_sources: u32,
    pub min_spacing: f64,
    /// Navigation grid spacing (metres) the node ids refer to; absent in files written before
    /// it was recorded (then the per-episode checks against the graph stand alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_size: Option<f64>,
    /// Fingerprint of the split's scenes and graphs (`batch::scene_fingerprint`): a dataset
    /// plays only on the very scenes and grid it was sampled on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_fingerprint: Option<String>,
    pub episodes: Vec<Episode>,
}

/// Most episodes in one dataset (the report's train set has 109 676).
pub const MAX_DATASET_EPISODES: usize = 2_000_000;
/// Largest dataset accepted, decompressed (bytes).
pub const MAX_DATASET_BYTES: u64 = 2 << 30;
/// Most sources of one episode (one per class; banks have at most this many classes).
pub const MAX_SOURCES: usize = 64;

impl Dataset {
    /// Serialises to gzip JSON bytes (deterministic: fixed header, field order as declared).
    pub fn to_gzip(&self) -> Result<Vec<u8>> {
        let json = serde_json::to_vec(self).map_err(|e| SimError::Internal(e.to_string()))?;
        let mut enc = flate2::GzBuilder::new()
            .mtime(0)
            .write(Vec::new(), flate2::Compression::new(6));
        enc.write_all(&json)
            .map_err(|e| SimError::Internal(e.to_string()))?;
        enc.finish().map_err(|e| SimError::Internal(e.to_string()))
    }

    /// Writes the dataset atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_gzip()?)
    }

    /// Reads a gzip (or plain) JSON dataset; truncated or malformed files give a
    /// `SimError::Dataset` naming the file.
    pub fn load(path: &Path) -> Result<Dataset> {
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_DATASET_BYTES + 1).read_to_end(&mut bytes))
            .map_err(|e| SimError::io(path, e))?;
        Dataset::from_bytes(bytes, path)
    }

    /// [`Dataset::load`] on the file's bytes; `path` names the file in errors.
    pub fn from_bytes(bytes: Vec<u8>, path: &Path) -> Result<Dataset> {
        let bad = |reason: String| SimError::Dataset {
            path: path.to_path_buf(),
            reason,
        };
        let text = if bytes.starts_with(&[0x1f, 0x8b]) {
            let mut s = Vec::new();
            flate2::read::GzDecoder::new(&bytes[..])
                .take(MAX_DATASET_BYTES + 1)
                .read_to_end(&mut s)
                .map_err(|e| {
                    bad(format!(
                        "expected a complete gzip stream ({e}); is the file truncated?"
                    ))
                })?;
            s
        } else {
            bytes
        };
        if text.len() as u64 > MAX_DATASET_BYTES {
            return Err(bad(format!(
                "larger than {MAX_DATASET_BYTES} bytes (decompressed); expected at most \
                 {MAX_DATASET_EPISODES} episodes"
            )));
        }
        let de = &mut serde_json::Deserializer::from_slice(&text);
        let ds: Dataset = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            bad(format!("field `{path}`: {}", e.into_inner()))
        })?;
        if ds.version != 1 {
            return Err(bad(format!("expected version 1, got {}", ds.version)));
        }
        if ds.episodes.is_empty() || ds.episodes.len() > MAX_DATASET_EPISODES {
            return Err(bad(format!(
                "episodes: expected 1..={MAX_DATASET_EPISODES} episodes, got {}",
                ds.episodes.len()
            )));
        }
        for (i, ep) in ds.episodes.iter().enumerate() {
            if ep.sources.len() > MAX_SOURCES {
                return Err(bad(format!(
                    "episodes[{i}].sources: expected at most {MAX_SOURCES} sources, got {}",
                    ep.sources.len()
                )));
            }
            if ep.sources.len() != ds.num_sources as usize {
                return Err(bad(format!(
                    "episodes[{i}].sources: {} sources, but the header's num_sources is {}",
                    ep.sources.len(),
                    ds.num_sources
                )));
            }
            if ep.sources.is_empty() || ep.target as usize >= ep.sources.len() {
                return Err(bad(format!(
                    "episodes[{i}].target: expected an index below the {} sources, got {}",
                    ep.sources.len(),
                    ep.target
                )));
            }
            if ep.start.heading > 3 {
                return Err(bad(format!(
                    "episodes[{i}].start.heading: expected 0..=3, got {}",
                    ep.start.heading
                )));
            }
        }
        Ok(ds)
    }
}
