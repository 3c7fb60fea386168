//! N environments stepped in parallel on the batch's own rayon pool, with next-step autoreset
//! (gymnasium 1.x `AutoresetMode.NEXT_STEP`, EnvPool): the step after an episode ends ignores
//! its action, starts the next episode and returns its first observation with reward 0.
//!
//! Determinism: env slot `i` owns the RNG `(seed, i)`, sensors are pure, and every output is
//! written to the slot's own rows, so results are bit-identical for any thread count.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::{EnvConfig, EpisodeOrder};
use crate::env::{EnvState, EpisodeMetrics, StepResult};
use crate::episode::{sample_episode, ClipPool, Dataset, Episode, MAX_DATASET_EPISODES};
use crate::error::{Result, SimError};
use crate::nav::{NavGraph, NUM_ACTIONS};
use crate::resources::{ClipBank, Resources, SceneEntry};
use crate::sensors::{DType, GroupScratch, SensorContext, SensorGroup, SensorOut, SensorSpec};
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

impl ObsBuf {
    fn zeros(dtype: DType, n: usize) -> ObsBuf {
        match dtype {
            DType::F32 => ObsBuf::F32(vec![0.0; n]),
            DType::U8 => ObsBuf::U8(vec![0; n]),
        }
    }
    fn len(&self) -> usize {
        match self {
            ObsBuf::F32(v) => v.len(),
            ObsBuf::U8(v) => v.len(),
        }
    }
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
    scratch: GroupScratch,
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
    /// The run seed: `cfg.seed`, or the last `reset(Some(seed))` (the config is never written).
    seed: u64,
    res: Arc<Resources>,
    sensors: SensorGroup,
    source: EpisodeSource,
    slots: Vec<Slot>,
    pool: rayon::ThreadPool,
    obs: Vec<ObsBuf>,
    info: Info,
    num_classes: usize,
}

/// The checks that need no scene: the config's own and the env count. `Batch::from_config`
/// runs them before it builds any scene, `Batch::new` for callers that bring their own.
fn check_batch_args(cfg: &EnvConfig, num_envs: usize) -> Result<()> {
    cfg.check()?;
    if num_envs == 0 || num_envs > MAX_NUM_ENVS {
        return Err(SimError::argument(
            "num_envs",
            format!("expected 1..={MAX_NUM_ENVS} envs, got {num_envs}"),
        ));
    }
    Ok(())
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
        check_batch_args(&cfg, num_envs)?;
        if scenes.is_empty() {
            return Err(SimError::config("scenes", "expected at least one scene"));
        }
        check_heights(&cfg, &scenes)?;
        let num_classes = bank.num_classes().max(1);
        match &source {
            EpisodeSource::Sample(pool) => {
                cfg.episode.check(pool.usable_classes().len())?;
                if bank.num_clips() > 0 {
                    bank.check_pool(pool)?;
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
        let sensors = SensorGroup::new(&cfg, &res)?;
        let obs_bytes: usize = sensors
            .specs()
            .map(|s| {
                let item = match s.dtype {
                    DType::F32 => 4,
                    DType::U8 => 1,
                };
                s.len().saturating_mul(item)
            })
            .fold(0usize, |a, b| a.saturating_add(b))
            .saturating_mul(num_envs);
        if obs_bytes > MAX_OBS_BYTES {
            return Err(SimError::argument(
                "num_envs",
                format!(
                    "{num_envs} envs of these sensors need {:.1} GiB of observations per step; \
                     expected at most {} GiB (fewer envs or smaller images)",
                    obs_bytes as f64 / f64::from(1u32 << 30),
                    MAX_OBS_BYTES >> 30
                ),
            ));
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.num_threads)
            .thread_name(|i| format!("savn-batch-{i}"))
            .build()
            .map_err(|e| SimError::Internal(format!("thread pool: {e}")))?;
        let obs = sensors
            .specs()
            .map(|s| ObsBuf::zeros(s.dtype, s.len() * num_envs))
            .collect();
        let mut batch = Batch {
            seed: cfg.seed,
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
        let seed = batch.seed;
        for i in 0..num_envs {
            let mut rng = rng_from(&[seed, i as u64]);
            let (si, ep) = next_episode(
                &batch.cfg,
                seed,
                &batch.res,
                &batch.source,
                num_envs,
                &mut rng,
                i,
                &mut 0,
            )?;
            let state = EnvState::reset(si, &batch.res.scenes[si].graph, ep)?;
            let scratch = batch.sensors.new_scratch();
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
        self.sensors.specs()
    }
    /// The batch's sensors (and the engine and renderer they share).
    pub fn sensors(&self) -> &SensorGroup {
        &self.sensors
    }
    /// The run seed episodes are sampled from.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// The observations of the last call, one `[N, ...shape]` buffer per sensor.
    pub fn observations(&self) -> &[ObsBuf] {
        &self.obs
    }
    /// Moves the observations of the last call out (no copy), leaving the batch to allocate
    /// fresh buffers on its next call: how the bindings hand them to numpy.
    pub fn take_observations(&mut self) -> Vec<ObsBuf> {
        std::mem::take(&mut self.obs)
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
            self.seed = seed;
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
            seed: self.seed,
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
        self.seed = snap.seed;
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
        if self.obs.len() != self.sensors.len()
            || self
                .obs
                .iter()
                .zip(self.sensors.specs())
                .any(|(b, s)| b.len() != s.len() * n)
        {
            self.obs = self
                .sensors
                .specs()
                .map(|s| ObsBuf::zeros(s.dtype, s.len() * n))
                .collect();
        }
        // One row of every sensor buffer per env.
        let mut rows: Vec<Vec<SensorOut<'_>>> =
            (0..n).map(|_| Vec::with_capacity(self.obs.len())).collect();
        for (buf, s) in self.obs.iter_mut().zip(self.sensors.specs()) {
            let len = s.len();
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
        let (cfg, seed, res, source, sensors) =
            (&self.cfg, self.seed, &self.res, &self.source, &self.sensors);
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
                        Some([]) => false,
                        Some(_) => slot.state.done,
                    };
                    if actions.is_some_and(|a| a.is_empty()) {
                        // Observation only (restore): the state is as it was.
                    } else if restart {
                        let (si, ep) = next_episode(
                            cfg,
                            seed,
                            res,
                            source,
                            n,
                            &mut slot.rng,
                            i,
                            &mut slot.cursor,
                        )?;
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
                    sensors.observe(&ctx, &mut slot.scratch, outs)?;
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

/// Most envs in one batch (documented in docs/limits.md).
pub const MAX_NUM_ENVS: usize = 4096;
/// Largest observation buffer of one batch step, all sensors and envs (bytes).
pub const MAX_OBS_BYTES: usize = 8 << 30;

/// The ears and the sources must be inside every scene (above the floor, below the ceiling).
fn check_heights(cfg: &EnvConfig, scenes: &[Arc<SceneEntry>]) -> Result<()> {
    let lowest = scenes
        .iter()
        .min_by(|a, b| a.scene.ceiling_height.total_cmp(&b.scene.ceiling_height));
    let Some(low) = lowest else { return Ok(()) };
    let ceiling = low.scene.ceiling_height;
    let uses_audio = cfg
        .sensors
        .iter()
        .any(|s| s.starts_with("audio") || s == "waveform");
    if uses_audio && cfg.audio.ear_height >= ceiling {
        return Err(SimError::config(
            "audio.ear_height",
            format!(
                "{} m is not below the ceiling of scene `{}` ({ceiling} m); expected ears \
                 between the floor and every ceiling",
                cfg.audio.ear_height, low.scene.id
            ),
        ));
    }
    if cfg.episode.source_height >= ceiling {
        return Err(SimError::config(
            "episode.source_height",
            format!(
                "{} m is not below the ceiling of scene `{}` ({ceiling} m)",
                cfg.episode.source_height, low.scene.id
            ),
        ));
    }
    Ok(())
}

/// A fingerprint of scenes with their graphs: ids, geometry (the scene JSON), grid spacing,
/// node positions and edges, hashed in order. Two scene sets with the same fingerprint give
/// node ids the same meaning, so a dataset sampled on one plays correctly on the other.
pub fn scene_fingerprint(scenes: &[Arc<SceneEntry>]) -> String {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |x: u64| h = crate::util::splitmix(h ^ x);
    for e in scenes {
        eat(crate::util::hash_str(&e.scene.id));
        eat(crate::util::hash_str(&e.scene.to_json()));
        let g = &e.graph;
        eat(g.grid_size().to_bits());
        eat(g.num_nodes() as u64);
        for p in g.positions() {
            eat(p[0].to_bits());
            eat(p[1].to_bits());
        }
        for (a, b) in g.edges() {
            eat(u64::from(a) << 32 | u64::from(b));
        }
    }
    format!("{h:016x}")
}

/// Checks a dataset episode against the graph it will play on: the nodes exist, each source
/// sits on its node, and the stored geodesic distance and optimal action count are the
/// graph's (they feed SPL and SNA, so an edited or foreign file cannot skew the metrics).
pub fn verify_episode(ep: &Episode, entry: &SceneEntry) -> std::result::Result<(), String> {
    let graph = &entry.graph;
    ep.validate(graph).map_err(|e| e.to_string())?;
    let ceiling = entry.scene.ceiling_height;
    for (k, s) in ep.sources.iter().enumerate() {
        let p = graph.position(s.node);
        let z = s.position[2];
        if !((p[0] - s.position[0]).abs() <= 1e-6 && (p[1] - s.position[1]).abs() <= 1e-6) {
            return Err(format!(
                "sources[{k}] is at ({}, {}) but node {} of scene `{}` is at ({}, {}); was the \
                 dataset sampled on another grid or scene set?",
                s.position[0], s.position[1], s.node, entry.scene.id, p[0], p[1]
            ));
        }
        if !(z.is_finite() && z >= 0.0 && z < ceiling) {
            return Err(format!(
                "sources[{k}].position: height {z} m; expected 0 <= z < the ceiling ({ceiling} m)"
            ));
        }
    }
    let goal = ep.target_source().node;
    let hops = graph.hops_from(goal)[ep.start.node as usize];
    if hops == u32::MAX {
        return Err(format!(
            "the target (node {goal}) is not reachable from the start (node {})",
            ep.start.node
        ));
    }
    let geodesic = f64::from(hops) * graph.grid_size();
    if (geodesic - ep.geodesic_distance).abs() > 1e-6 {
        return Err(format!(
            "geodesic_distance is {} but the graph gives {geodesic} m",
            ep.geodesic_distance
        ));
    }
    let optimal = graph.optimal_actions(ep.start, goal);
    if optimal != Some(ep.optimal_actions) {
        return Err(format!(
            "optimal_actions is {} but the graph gives {}",
            ep.optimal_actions,
            optimal.map_or("none".to_string(), |o| o.to_string())
        ));
    }
    Ok(())
}

/// Checks a dataset episode against its scene's graph and the bank.
pub fn check_episode(ep: &Episode, graph: &NavGraph, bank: &ClipBank) -> Result<()> {
    ep.validate(graph)?;
    if bank.num_clips() == 0 {
        return Ok(());
    }
    for s in &ep.sources {
        if bank.class_of(s.clip_id) != Some(s.class_id) {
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

#[allow(clippy::too_many_arguments)]
fn next_episode(
    cfg: &EnvConfig,
    seed: u64,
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
                seed,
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

/// The scenes of `split` of `cfg.scenes` with their graphs: generated (procedural) or read
/// from their files (every file of the set is read and checked, see
/// `SceneSetConfig::load_files`); graphs are built in parallel and the result does not depend
/// on the thread count.
pub fn build_scenes(cfg: &EnvConfig, split: &str) -> Result<Vec<Arc<SceneEntry>>> {
    cfg.scenes.check()?;
    if cfg.scenes.split_indices(split)?.is_empty() {
        return Err(SimError::config(
            format!("scenes.{split}"),
            "expected at least one scene in the split",
        ));
    }
    let scenes = cfg.scenes.build(split)?;
    let entries: Vec<Result<Arc<SceneEntry>>> = scenes
        .into_par_iter()
        .map(|scene| {
            let graph = NavGraph::build(&scene, &cfg.nav)?;
            Ok(Arc::new(SceneEntry { scene, graph }))
        })
        .collect();
    entries.into_iter().collect()
}

/// Where a batch over `scenes` (the scenes of `cfg.split`) gets its episodes: the dataset file
/// `episodes` (which must be of that split and scene set) or, without one, sampled from `pool`.
///
/// The dataset's header must match what the batch plays: split, scene set and seed, grid
/// spacing and scene fingerprint (where the file records them), number of sources, and, when
/// `sounds` = (bank name, bank split kind) is given, the sound bank and split its clip ids
/// come from. Every episode is then verified against its graph ([`verify_episode`]).
pub fn episode_source(
    cfg: &EnvConfig,
    scenes: &[Arc<SceneEntry>],
    episodes: Option<&Path>,
    pool: ClipPool,
    sounds: Option<(&str, &str)>,
) -> Result<EpisodeSource> {
    let Some(path) = episodes else {
        return Ok(EpisodeSource::Sample(pool));
    };
    let ds = Dataset::load(path)?;
    let bad = |reason: String| SimError::Dataset {
        path: path.to_path_buf(),
        reason,
    };
    if ds.split != cfg.split || ds.scene_seed != cfg.scenes.seed || ds.scene_set != cfg.scenes.name
    {
        return Err(bad(format!(
            "made for split `{}` of scene set `{}` seed {}, but the config asks for split `{}` \
             of scene set `{}` seed {}",
            ds.split, ds.scene_set, ds.scene_seed, cfg.split, cfg.scenes.name, cfg.scenes.seed
        )));
    }
    if let Some(g) = ds.grid_size {
        if g != cfg.nav.grid_size {
            return Err(bad(format!(
                "made on a {g} m navigation grid, but the config's nav.grid_size is {} m (node \
                 ids would point at other cells)",
                cfg.nav.grid_size
            )));
        }
    }
    if let Some(f) = &ds.scene_fingerprint {
        let here = scene_fingerprint(scenes);
        if *f != here {
            return Err(bad(format!(
                "scene_fingerprint {f} differs from this config's scenes and graphs ({here}): \
                 the dataset was sampled on other scenes, another grid or another agent radius"
            )));
        }
    }
    if ds.num_sources != cfg.episode.num_sources {
        return Err(bad(format!(
            "episodes of {} sources, but the config's episode.num_sources is {}",
            ds.num_sources, cfg.episode.num_sources
        )));
    }
    if let Some((bank, split)) = sounds {
        if ds.sound_bank != bank || ds.sound_split != split {
            return Err(bad(format!(
                "clips from sound bank `{}` split `{}`, but the config plays bank `{bank}` \
                 split `{split}` (sounds.bank, sounds.split)",
                ds.sound_bank, ds.sound_split
            )));
        }
    }
    let origin = path.display().to_string();
    let eps = resolve_episodes(ds.episodes, scenes, &origin)?;
    eps.par_iter().enumerate().try_for_each(|(i, (si, ep))| {
        crate::util::check_interrupt()?;
        verify_episode(ep, &scenes[*si])
            .map_err(|r| bad(format!("episodes[{i}] (episode {}): {r}", ep.episode_id)))
    })?;
    Ok(EpisodeSource::Fixed(eps))
}

impl Batch {
    /// A batch of `num_envs` envs as a config describes it: the scenes of `cfg.split`, episodes
    /// from the dataset file `episodes` or sampled from the clips of `bank` flagged in `keep`;
    /// `sounds` (bank name, split kind) is checked against the dataset's header.
    #[allow(clippy::too_many_arguments)]
    pub fn from_config(
        cfg: EnvConfig,
        bank: Arc<ClipBank>,
        keep: &[bool],
        episodes: Option<&Path>,
        sounds: Option<(&str, &str)>,
        num_envs: usize,
    ) -> Result<Batch> {
        check_batch_args(&cfg, num_envs)?;
        let pool = bank.pool(keep)?;
        let scenes = build_scenes(&cfg, &cfg.split)?;
        let source = episode_source(&cfg, &scenes, episodes, pool, sounds)?;
        Batch::new(cfg, scenes, bank, source, num_envs)
    }
}

/// `num` episodes of `split`, spread round-robin over its scenes, or all on scene `scene` (an
/// index within the split).
pub fn sample_episodes(
    cfg: &EnvConfig,
    split: &str,
    scene: Option<usize>,
    num: usize,
    seed: u64,
    pool: &ClipPool,
) -> Result<Vec<Episode>> {
    if num == 0 || num > MAX_DATASET_EPISODES {
        return Err(SimError::argument(
            "num",
            format!("expected 1..={MAX_DATASET_EPISODES} episodes, got {num}"),
        ));
    }
    let mut scenes = build_scenes(cfg, split)?;
    if let Some(i) = scene {
        if i >= scenes.len() {
            return Err(SimError::argument(
                "scene",
                format!(
                    "expected a scene index < {} in split {split}, got {i}",
                    scenes.len()
                ),
            ));
        }
        scenes = vec![scenes.swap_remove(i)];
    }
    sample_dataset(cfg, &scenes, num, seed, pool)
}

/// The dataset of `num` episodes of `split` (round-robin over its scenes) drawn from `pool`,
/// with the provenance a dataset file records (`sound_bank`, `sound_split` name the clips).
pub fn generate_dataset(
    cfg: &EnvConfig,
    split: &str,
    num: usize,
    seed: u64,
    pool: &ClipPool,
    sound_bank: &str,
    sound_split: &str,
) -> Result<Dataset> {
    if num == 0 || num > MAX_DATASET_EPISODES {
        return Err(SimError::argument(
            "num",
            format!("expected 1..={MAX_DATASET_EPISODES} episodes, got {num}"),
        ));
    }
    let scenes = build_scenes(cfg, split)?;
    let episodes = sample_dataset(cfg, &scenes, num, seed, pool)?;
    Ok(Dataset {
        version: 1,
        scene_set: cfg.scenes.name.clone(),
        scene_seed: cfg.scenes.seed,
        split: split.to_string(),
        sound_bank: sound_bank.to_string(),
        sound_split: sound_split.to_string(),
        seed,
        num_sources: cfg.episode.num_sources,
        min_spacing: cfg.episode.min_spacing,
        grid_size: Some(cfg.nav.grid_size),
        scene_fingerprint: Some(scene_fingerprint(&scenes)),
        episodes,
    })
}

/// The number of episodes of `episodes` on each scene id.
pub fn episodes_per_scene(episodes: &[Episode]) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for ep in episodes {
        *counts.entry(ep.scene_id.clone()).or_insert(0) += 1;
    }
    counts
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
            crate::util::check_interrupt()?;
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
