//! N environments stepped in parallel on the batch's own rayon pool, with next-step autoreset
//! (gymnasium 1.x `AutoresetMode.NEXT_STEP`, EnvPool): the step after an episode ends ignores
//! its action, starts the next episode and returns its first observation with reward 0.
//!
//! Determinism: env slot `i` owns the RNG `(seed, i)`, sensors are pure, and every output is
//! written to the slot's own rows, so results are bit-identical for any thread count.

use std::any::Any;
use std::sync::Arc;

use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::{EnvConfig, EpisodeOrder};
use crate::env::{EnvState, EpisodeMetrics, StepResult};
use crate::episode::{sample_episode, ClipPool, Episode};
use crate::error::{Result, SimError};
use crate::nav::{NavGraph, NUM_ACTIONS};
use crate::sensors::{
    build_sensor, ClipBank, DType, Resources, SceneEntry, Sensor, SensorContext, SensorOut,
    SensorSpec,
};
use crate::util::rng_from;

/// Where episodes come from.
pub enum EpisodeSource {
    /// Sampled on the fly from the env's RNG (scene uniform, then `sample_episode`).
    Sample(ClipPool),
    /// A fixed list (from a dataset): `(scene index, episode)`.
    Fixed(Vec<(usize, Episode)>),
}

/// Per-env scalar outputs of the last call, one entry per env (row-aligned with the sensors).
#[derive(Clone, Debug, Default)]
pub struct Info {
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// The observation is the first of a new episode (after reset or autoreset).
    pub is_first: Vec<bool>,
    pub target_class: Vec<i64>,
    /// [N * num_classes]: 1 for every class playing in the episode.
    pub classes_present: Vec<f32>,
    pub geodesic: Vec<f32>,
    pub on_target: Vec<bool>,
    pub collided: Vec<bool>,
    /// Episode metrics, valid where `terminated || truncated` (0 elsewhere).
    pub success: Vec<f32>,
    pub spl: Vec<f32>,
    pub sna: Vec<f32>,
    pub path_length: Vec<f32>,
    pub num_actions: Vec<i64>,
    pub collisions: Vec<i64>,
    pub scene_index: Vec<i64>,
    pub episode_id: Vec<i64>,
    pub step: Vec<i64>,
}

/// A sensor's buffer for all envs.
pub enum ObsBuf {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SlotSnapshot {
    env: crate::env::EnvSnapshot,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
    cursor: usize,
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchSnapshot {
    seed: u64,
    envs: Vec<SlotSnapshot>,
}

struct Slot {
    state: EnvState,
    rng: ChaCha8Rng,
    scratch: Vec<Box<dyn Any + Send>>,
    /// Next dataset position for sequential order.
    cursor: usize,
}

/// What one env reports for one call.
#[derive(Clone, Copy, Default)]
struct Row {
    step: StepResult,
    first: bool,
    metrics: EpisodeMetrics,
}

/// A batch of environments.
pub struct Batch {
    cfg: EnvConfig,
    res: Arc<Resources>,
    sensors: Vec<Box<dyn Sensor>>,
    source: EpisodeSource,
    slots: Vec<Slot>,
    pool: rayon::ThreadPool,
    obs: Vec<ObsBuf>,
    info: Info,
    num_classes: usize,
}

impl Batch {
    /// Builds `num_envs` envs over `scenes` (already validated) with the sensors of `cfg`.
    pub fn new(
        cfg: EnvConfig,
        scenes: Vec<Arc<SceneEntry>>,
        bank: Arc<ClipBank>,
        source: EpisodeSource,
        num_envs: usize,
    ) -> Result<Batch> {
        cfg.check()?;
        if num_envs == 0 {
            return Err(SimError::argument("num_envs", "expected at least 1 env"));
        }
        if scenes.is_empty() {
            return Err(SimError::config("scenes", "expected at least one scene"));
        }
        if bank.num_clips() > 0 {
            bank.validate()?;
        }
        let num_classes = bank.num_classes.max(1);
        match &source {
            EpisodeSource::Sample(pool) => {
                cfg.episode.check(pool.usable_classes().len())?;
                for (c, clips) in pool.by_class.iter().enumerate() {
                    if let Some(&bad) = clips.iter().find(|&&id| {
                        bank.num_clips() > 0
                            && (id as usize >= bank.num_clips()
                                || bank.class_of_clip[id as usize] as usize != c)
                    }) {
                        return Err(SimError::audio(
                            "clip_pool",
                            format!("clip {bad} listed under class {c} is not a clip of that class in the bank"),
                        ));
                    }
                }
            }
            EpisodeSource::Fixed(eps) => {
                if eps.is_empty() {
                    return Err(SimError::argument(
                        "episodes",
                        "expected at least one episode",
                    ));
                }
                for (si, ep) in eps {
                    let entry = scenes.get(*si).ok_or_else(|| {
                        SimError::argument("episodes", format!("scene index {si} out of range"))
                    })?;
                    check_episode(ep, &entry.graph, &bank)?;
                }
            }
        }
        let res = Arc::new(Resources { scenes, bank });
        let sensors = cfg
            .sensors
            .iter()
            .map(|name| build_sensor(name, &cfg, &res))
            .collect::<Result<Vec<_>>>()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.num_threads)
            .thread_name(|i| format!("savn-batch-{i}"))
            .build()
            .map_err(|e| SimError::Internal(format!("thread pool: {e}")))?;
        let obs = sensors
            .iter()
            .map(|s| {
                let n = s.spec().len() * num_envs;
                match s.spec().dtype {
                    DType::F32 => ObsBuf::F32(vec![0.0; n]),
                    DType::U8 => ObsBuf::U8(vec![0; n]),
                }
            })
            .collect();
        let mut batch = Batch {
            cfg,
            res,
            sensors,
            source,
            slots: Vec::with_capacity(num_envs),
            pool,
            obs,
            info: Info::default(),
            num_classes,
        };
        let seed = batch.cfg.seed;
        for i in 0..num_envs {
            let mut rng = rng_from(&[seed, i as u64]);
            let (si, ep) = next_episode(
                &batch.cfg,
                &batch.res,
                &batch.source,
                num_envs,
                &mut rng,
                i,
                &mut 0,
            )?;
            let state = EnvState::reset(si, &batch.res.scenes[si].graph, ep)?;
            let scratch = batch.sensors.iter().map(|s| s.new_scratch()).collect();
            batch.slots.push(Slot {
                state,
                rng,
                scratch,
                cursor: 0,
            });
        }
        batch.resize_info();
        Ok(batch)
    }

    fn resize_info(&mut self) {
        let n = self.slots.len();
        let i = &mut self.info;
        i.reward = vec![0.0; n];
        i.terminated = vec![false; n];
        i.truncated = vec![false; n];
        i.is_first = vec![false; n];
        i.target_class = vec![0; n];
        i.classes_present = vec![0.0; n * self.num_classes];
        i.geodesic = vec![0.0; n];
        i.on_target = vec![false; n];
        i.collided = vec![false; n];
        i.success = vec![0.0; n];
        i.spl = vec![0.0; n];
        i.sna = vec![0.0; n];
        i.path_length = vec![0.0; n];
        i.num_actions = vec![0; n];
        i.collisions = vec![0; n];
        i.scene_index = vec![0; n];
        i.episode_id = vec![0; n];
        i.step = vec![0; n];
    }

    pub fn num_envs(&self) -> usize {
        self.slots.len()
    }
    pub fn num_classes(&self) -> usize {
        self.num_classes
    }
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }
    pub fn resources(&self) -> &Resources {
        &self.res
    }
    /// The sensors' specs, in config order (row-aligned with [`Batch::observations`]).
    pub fn specs(&self) -> impl Iterator<Item = &SensorSpec> + '_ {
        self.sensors.iter().map(|s| s.spec())
    }
    pub fn observations(&self) -> &[ObsBuf] {
        &self.obs
    }
    pub fn info(&self) -> &Info {
        &self.info
    }
    /// The episode env `i` is playing.
    pub fn episode(&self, i: usize) -> Result<&Episode> {
        self.slots.get(i).map(|s| &s.state.episode).ok_or_else(|| {
            SimError::argument(
                "env",
                format!("expected an env index < {}, got {i}", self.slots.len()),
            )
        })
    }
    /// The scene index of env `i`'s episode.
    pub fn scene_index(&self, i: usize) -> Result<usize> {
        self.slots
            .get(i)
            .map(|s| s.state.scene_index)
            .ok_or_else(|| {
                SimError::argument(
                    "env",
                    format!("expected an env index < {}, got {i}", self.slots.len()),
                )
            })
    }

    /// Starts a new episode in every env and fills the observations and info. With a `seed`,
    /// env `i`'s RNG restarts from `(seed, i)` (and sequential datasets from their first
    /// episode); without one, the RNGs continue, so successive resets give new episodes.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<()> {
        if let Some(seed) = seed {
            self.cfg.seed = seed;
            for (i, slot) in self.slots.iter_mut().enumerate() {
                slot.rng = rng_from(&[seed, i as u64]);
                slot.cursor = 0;
            }
        }
        let n = self.slots.len();
        self.run(None, n)
    }

    /// The batch's resumable state as JSON: per env its episode, pose, counters and RNG
    /// position. `restore` of it continues every env exactly (same episodes, observations and
    /// rewards), which is what a training run needs to resume bit for bit.
    pub fn snapshot(&self) -> String {
        let envs = self
            .slots
            .iter()
            .map(|s| SlotSnapshot {
                env: s.state.snapshot(),
                rng_seed: s.rng.get_seed(),
                rng_stream: s.rng.get_stream(),
                rng_word_pos: s.rng.get_word_pos(),
                cursor: s.cursor,
            })
            .collect();
        serde_json::to_string(&BatchSnapshot {
            seed: self.cfg.seed,
            envs,
        })
        .unwrap_or_default()
    }

    /// Restores a state written by `snapshot` on a batch of the same config and size. The
    /// observations are recomputed from the restored poses (the sensors are pure functions of
    /// the state), so they equal the ones the snapshot was taken after.
    pub fn restore(&mut self, json: &str) -> Result<()> {
        let snap: BatchSnapshot = serde_json::from_str(json).map_err(|e| SimError::Argument {
            field: "state".into(),
            reason: format!("not a batch snapshot: {e}"),
        })?;
        if snap.envs.len() != self.slots.len() {
            return Err(SimError::Argument {
                field: "state.envs".into(),
                reason: format!(
                    "snapshot of {} envs, this batch has {}",
                    snap.envs.len(),
                    self.slots.len()
                ),
            });
        }
        let mut states = Vec::with_capacity(snap.envs.len());
        for (i, e) in snap.envs.iter().enumerate() {
            let entry =
                self.res
                    .scenes
                    .get(e.env.scene_index)
                    .ok_or_else(|| SimError::Argument {
                        field: format!("state.envs[{i}].scene_index"),
                        reason: format!(
                            "expected < {} (the batch's scenes), got {}",
                            self.res.scenes.len(),
                            e.env.scene_index
                        ),
                    })?;
            if entry.scene.id != e.env.episode.scene_id {
                return Err(SimError::Argument {
                    field: format!("state.envs[{i}].episode.scene_id"),
                    reason: format!(
                        "`{}` but the batch's scene {} is `{}` (another config?)",
                        e.env.episode.scene_id, e.env.scene_index, entry.scene.id
                    ),
                });
            }
            check_episode(&e.env.episode, &entry.graph, &self.res.bank)?;
            states.push(EnvState::from_snapshot(&entry.graph, e.env.clone())?);
        }
        self.cfg.seed = snap.seed;
        for ((slot, state), e) in self.slots.iter_mut().zip(states).zip(snap.envs) {
            slot.state = state;
            slot.rng = ChaCha8Rng::from_seed(e.rng_seed);
            slot.rng.set_stream(e.rng_stream);
            slot.rng.set_word_pos(e.rng_word_pos);
            slot.cursor = e.cursor;
        }
        let n = self.slots.len();
        self.run(Some(&[]), n)
    }

    /// Steps every env with `actions[i]` (0..4). Envs whose episode ended on the previous call
    /// ignore their action and start the next episode (next-step autoreset).
    pub fn step(&mut self, actions: &[i64]) -> Result<()> {
        let n = self.slots.len();
        if actions.len() != n {
            return Err(SimError::Action {
                reason: format!("expected {n} actions (one per env), got {}", actions.len()),
            });
        }
        if let Some((i, a)) = actions
            .iter()
            .enumerate()
            .find(|(_, &a)| !(0..i64::from(NUM_ACTIONS)).contains(&a))
        {
            return Err(SimError::Action {
                reason: format!("expected actions in 0..{NUM_ACTIONS} (0 Stop, 1 MoveForward, 2 TurnLeft, 3 TurnRight), got {a} at env {i}"),
            });
        }
        self.run(Some(actions), n)
    }

    fn run(&mut self, actions: Option<&[i64]>, n: usize) -> Result<()> {
        // One row of every sensor buffer per env.
        let mut rows: Vec<Vec<SensorOut<'_>>> =
            (0..n).map(|_| Vec::with_capacity(self.obs.len())).collect();
        for (buf, s) in self.obs.iter_mut().zip(&self.sensors) {
            let len = s.spec().len();
            match buf {
                ObsBuf::F32(v) => {
                    for (r, c) in rows.iter_mut().zip(v.chunks_mut(len)) {
                        r.push(SensorOut::F32(c));
                    }
                }
                ObsBuf::U8(v) => {
                    for (r, c) in rows.iter_mut().zip(v.chunks_mut(len)) {
                        r.push(SensorOut::U8(c));
                    }
                }
            }
        }
        let (cfg, res, source, sensors) = (&self.cfg, &self.res, &self.source, &self.sensors);
        let results: Vec<Result<Row>> = self.pool.install(|| {
            self.slots
                .par_iter_mut()
                .zip(rows.into_par_iter())
                .enumerate()
                .map(|(i, (slot, outs))| {
                    let mut row = Row::default();
                    // None: reset every env; Some(empty): observe the current states only.
                    let restart = match actions {
                        None => true,
                        Some(a) if a.is_empty() => false,
                        Some(_) => slot.state.done,
                    };
                    if actions.is_some_and(|a| a.is_empty()) {
                        // Observation only (restore): the state is as it was.
                    } else if restart {
                        let (si, ep) =
                            next_episode(cfg, res, source, n, &mut slot.rng, i, &mut slot.cursor)?;
                        slot.state.restart(si, &res.scenes[si].graph, ep)?;
                        row.first = true;
                    } else {
                        let a = actions.map(|a| a[i]).unwrap_or(0) as u8;
                        let graph = &res.scenes[slot.state.scene_index].graph;
                        row.step = slot.state.step(graph, a, &cfg.reward, cfg.max_steps)?;
                        if slot.state.done {
                            row.metrics = slot.state.metrics;
                        }
                    }
                    let si = slot.state.scene_index;
                    let ctx = SensorContext {
                        scene_index: si,
                        scene: &res.scenes[si],
                        episode: &slot.state.episode,
                        pose: slot.state.pose,
                        step: slot.state.step,
                    };
                    for ((s, scratch), out) in sensors.iter().zip(slot.scratch.iter_mut()).zip(outs)
                    {
                        s.observe(&ctx, scratch.as_mut(), out)?;
                    }
                    Ok(row)
                })
                .collect()
        });
        let c = self.num_classes;
        for (i, r) in results.into_iter().enumerate() {
            let r = r?;
            let st = &self.slots[i].state;
            let info = &mut self.info;
            info.reward[i] = r.step.reward;
            info.terminated[i] = r.step.terminated;
            info.truncated[i] = r.step.truncated;
            info.is_first[i] = r.first;
            info.collided[i] = r.step.collided;
            info.target_class[i] = i64::from(st.episode.target_source().class_id);
            let present = &mut info.classes_present[i * c..(i + 1) * c];
            present.fill(0.0);
            for s in &st.episode.sources {
                if let Some(p) = present.get_mut(s.class_id as usize) {
                    *p = 1.0;
                }
            }
            info.geodesic[i] = st.distance_to_target() as f32;
            info.on_target[i] = st.on_target();
            info.success[i] = r.metrics.success;
            info.spl[i] = r.metrics.spl;
            info.sna[i] = r.metrics.sna;
            info.path_length[i] = r.metrics.path_length;
            info.num_actions[i] = i64::from(r.metrics.num_actions);
            info.collisions[i] = i64::from(r.metrics.collisions);
            info.scene_index[i] = st.scene_index as i64;
            info.episode_id[i] = st.episode.episode_id as i64;
            info.step[i] = i64::from(st.step);
        }
        Ok(())
    }
}

/// Checks a dataset episode against its scene's graph and the bank.
pub fn check_episode(ep: &Episode, graph: &NavGraph, bank: &ClipBank) -> Result<()> {
    ep.validate(graph)?;
    if bank.num_clips() == 0 {
        return Ok(());
    }
    for s in &ep.sources {
        let ok = (s.clip_id as usize) < bank.num_clips()
            && bank.class_of_clip[s.clip_id as usize] == s.class_id;
        if !ok {
            return Err(SimError::argument(
                "episode.sources.clip_id",
                format!(
                    "episode {}: clip {} is not a clip of class {} in the sound bank ({} clips); \
                     was the dataset made with another bank?",
                    ep.episode_id,
                    s.clip_id,
                    s.class_id,
                    bank.num_clips()
                ),
            ));
        }
    }
    Ok(())
}

fn next_episode(
    cfg: &EnvConfig,
    res: &Resources,
    source: &EpisodeSource,
    num_envs: usize,
    rng: &mut ChaCha8Rng,
    slot: usize,
    cursor: &mut usize,
) -> Result<(usize, Episode)> {
    match source {
        EpisodeSource::Sample(pool) => {
            let si = rng.random_range(0..res.scenes.len());
            let index: u64 = rng.random::<u32>().into();
            let entry = &res.scenes[si];
            let ep = sample_episode(
                &entry.graph,
                &entry.scene.id,
                si as u64,
                cfg.seed,
                index,
                &cfg.episode,
                pool,
            )?;
            Ok((si, ep))
        }
        EpisodeSource::Fixed(eps) => {
            let k = match cfg.episode_order {
                EpisodeOrder::Random => rng.random_range(0..eps.len()),
                EpisodeOrder::Sequential => {
                    let k = (slot + *cursor * num_envs) % eps.len();
                    *cursor += 1;
                    k
                }
            };
            Ok(eps[k].clone())
        }
    }
}

/// Generates the scenes of `cfg.split` of `cfg.scenes` with their graphs (in parallel; the
/// result does not depend on the thread count).
pub fn build_scenes(cfg: &EnvConfig, split: &str) -> Result<Vec<Arc<SceneEntry>>> {
    cfg.scenes.check()?;
    let ids = cfg.scenes.split_ids(split)?;
    if ids.is_empty() {
        return Err(SimError::config(
            format!("scenes.{split}"),
            "expected at least one scene in the split",
        ));
    }
    ids.into_par_iter()
        .map(|(i, _)| {
            let scene = cfg.scenes.build_one(i)?;
            let graph = NavGraph::build(&scene, &cfg.nav)?;
            Ok(Arc::new(SceneEntry { scene, graph }))
        })
        .collect()
}

/// Matches dataset episodes to the scenes they name.
pub fn resolve_episodes(
    episodes: Vec<Episode>,
    scenes: &[Arc<SceneEntry>],
    origin: &str,
) -> Result<Vec<(usize, Episode)>> {
    let index: std::collections::HashMap<&str, usize> = scenes
        .iter()
        .enumerate()
        .map(|(i, s)| (s.scene.id.as_str(), i))
        .collect();
    episodes
        .into_iter()
        .map(|ep| match index.get(ep.scene_id.as_str()) {
            Some(&i) => Ok((i, ep)),
            None => Err(SimError::Dataset {
                path: origin.into(),
                reason: format!(
                    "episode {} refers to scene `{}`, which is not in this split of the scene set (have: {})",
                    ep.episode_id,
                    ep.scene_id,
                    scenes.iter().map(|s| s.scene.id.as_str()).collect::<Vec<_>>().join(", ")
                ),
            }),
        })
        .collect()
}

/// `num` episodes spread round-robin over `scenes` (episode k on scene k mod S, index k), in
/// parallel; identical for any thread count.
pub fn sample_dataset(
    cfg: &EnvConfig,
    scenes: &[Arc<SceneEntry>],
    num: usize,
    seed: u64,
    pool: &ClipPool,
) -> Result<Vec<Episode>> {
    cfg.episode.check(pool.usable_classes().len())?;
    (0..num)
        .into_par_iter()
        .map(|k| {
            let si = k % scenes.len();
            let e = &scenes[si];
            sample_episode(
                &e.graph,
                &e.scene.id,
                si as u64,
                seed,
                k as u64,
                &cfg.episode,
                pool,
            )
        })
        .collect()
}
