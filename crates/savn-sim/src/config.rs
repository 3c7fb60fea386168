//! The simulator's configuration: one typed value, deserialised once (unknown keys are
//! errors naming the key), checked once, then passed by reference. Python's `savn.config`
//! owns the YAML files and hands the `env` section here as JSON.

use serde::{Deserialize, Serialize};

use crate::acoustics::AudioConfig;
use crate::episode::EpisodeConfig;
use crate::error::{Result, SimError};
use crate::nav::NavConfig;
use crate::scene::sets::SceneSetConfig;
use crate::vision::VisionConfig;

/// Reward terms (DESIGN.md, Reward and metrics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Reward for calling Stop on the target node.
    pub success: f64,
    /// Reward for a step that reduces the geodesic distance (and penalty for one that increases it).
    pub progress: f64,
    /// Reward added to every action (negative: a time penalty).
    pub slack: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            success: 10.0,
            progress: 0.25,
            slack: -0.01,
        }
    }
}

/// How an env picks its next episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeOrder {
    /// Uniformly at random from the env's own RNG (training).
    Random,
    /// Env i plays episodes i, i + N, i + 2N, ... of the dataset, then wraps (evaluation).
    Sequential,
}

/// Configuration of a batch of environments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Which scenes to build.
    pub scenes: SceneSetConfig,
    /// Scene split the envs play when sampling episodes on the fly: train, val or test.
    pub split: String,
    pub nav: NavConfig,
    pub episode: EpisodeConfig,
    pub reward: RewardConfig,
    /// Episode length limit in actions.
    pub max_steps: u32,
    /// Observation sensors, by name (see `sensors::SENSOR_NAMES`).
    pub sensors: Vec<String>,
    pub audio: AudioConfig,
    pub vision: VisionConfig,
    pub episode_order: EpisodeOrder,
    /// Run seed: env slot i draws from RNG (seed, i).
    pub seed: u64,
    /// Worker threads of the batch's own pool (0 = one per core).
    pub num_threads: usize,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            scenes: SceneSetConfig::default(),
            split: "train".into(),
            nav: NavConfig::default(),
            episode: EpisodeConfig::default(),
            reward: RewardConfig::default(),
            max_steps: 500,
            sensors: vec!["rgb".into(), "depth".into(), "audio".into()],
            audio: AudioConfig::default(),
            vision: VisionConfig::default(),
            episode_order: EpisodeOrder::Random,
            seed: 0,
            num_threads: 0,
        }
    }
}

impl EnvConfig {
    /// Parses JSON; unknown keys and wrong types are errors naming the key path.
    pub fn from_json(text: &str) -> Result<EnvConfig> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let cfg: EnvConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let field = match crate::scene::json_error_field(&inner) {
                Some(name) if path == "." => name,
                Some(name) => format!("{path}.{name}"),
                None => path,
            };
            SimError::config(field, inner.to_string())
        })?;
        cfg.check()?;
        Ok(cfg)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    pub fn check(&self) -> Result<()> {
        if !matches!(self.split.as_str(), "train" | "val" | "test") {
            return Err(SimError::config(
                "split",
                format!("expected train, val or test, got `{}`", self.split),
            ));
        }
        if self.max_steps == 0 {
            return Err(SimError::config("max_steps", "expected at least 1"));
        }
        self.nav.check()?;
        self.episode.check_fields()?;
        self.scenes.check()?;
        self.vision.check()?;
        self.audio.check()?;
        for (i, s) in self.sensors.iter().enumerate() {
            if self.sensors[..i].contains(s) {
                return Err(SimError::config(
                    "sensors",
                    format!("sensor `{s}` listed twice"),
                ));
            }
        }
        Ok(())
    }
}
