//! The batch of environments, scene sets and episode datasets, for Python.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use super::{IntoPy, PyScene};
use crate::batch::{build_scenes, resolve_episodes, sample_dataset, Batch, EpisodeSource, ObsBuf};
use crate::config::EnvConfig;
use crate::episode::{ClipPool, Dataset};
use crate::sensors::{ClipBank, DType, SceneEntry};
use crate::SimError;

/// The sound bank as handed in: clips [N, L] float32, class ids [N], split mask [N].
fn clip_inputs(
    clips: Option<PyReadonlyArray2<'_, f32>>,
    class_ids: PyReadonlyArray1<'_, i64>,
    keep: PyReadonlyArray1<'_, bool>,
    num_classes: usize,
    sample_rate: u32,
) -> crate::Result<(ClipBank, ClipPool)> {
    let ids = class_ids
        .as_slice()
        .map_err(|e| SimError::audio("class_ids", e.to_string()))?;
    let keep = keep
        .as_slice()
        .map_err(|e| SimError::audio("keep", e.to_string()))?;
    if keep.len() != ids.len() {
        return Err(SimError::audio(
            "keep",
            format!(
                "expected one flag per clip ({}), got {}",
                ids.len(),
                keep.len()
            ),
        ));
    }
    let mut class_of_clip = Vec::with_capacity(ids.len());
    for (i, &c) in ids.iter().enumerate() {
        if c < 0 || c as usize >= num_classes {
            return Err(SimError::audio(
                "class_ids",
                format!("expected class ids in [0, {num_classes}), got {c} for clip {i}"),
            ));
        }
        class_of_clip.push(c as u32);
    }
    let bank = match clips {
        Some(c) => {
            let shape = c.shape().to_vec();
            if shape[0] != ids.len() {
                return Err(SimError::audio(
                    "clips",
                    format!(
                        "expected [{} clips, samples], got shape {shape:?}",
                        ids.len()
                    ),
                ));
            }
            let data = c.as_array().iter().copied().collect::<Vec<f32>>();
            let b = ClipBank {
                clips: data,
                clip_len: shape[1],
                class_of_clip: class_of_clip.clone(),
                num_classes,
                sample_rate,
            };
            b.validate()?;
            b
        }
        None => ClipBank {
            class_of_clip: class_of_clip.clone(),
            num_classes,
            sample_rate,
            ..ClipBank::default()
        },
    };
    let pool = ClipPool::from_labels(&class_of_clip, keep, num_classes);
    Ok((bank, pool))
}

fn f32_array<'py>(py: Python<'py>, v: &[f32], shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_slice(py, v)
        .reshape(shape.to_vec())?
        .into_any())
}

/// N environments stepped in parallel in Rust (next-step autoreset).
#[pyclass(name = "BatchSim", module = "savn._sim")]
pub struct PyBatch {
    /// A Mutex makes the class Sync (sensor scratch is Send only); `&mut self` methods never
    /// contend, so locking costs nothing.
    batch: Mutex<Batch>,
    scenes: Vec<Arc<SceneEntry>>,
}

#[pymethods]
impl PyBatch {
    /// `config_json`: the env section of a savn config as JSON. `clips`: float32 [N, L] or None
    /// (no audio sensors); `class_ids`: int64 [N]; `keep`: bool [N], the clips of the split
    /// episodes draw from. `episodes`: a dataset file to play instead of sampling on the fly.
    #[new]
    #[pyo3(signature = (config_json, num_envs, class_ids, keep, num_classes, clips=None, sample_rate=16000, episodes=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        config_json: &str,
        num_envs: usize,
        class_ids: PyReadonlyArray1<'_, i64>,
        keep: PyReadonlyArray1<'_, bool>,
        num_classes: usize,
        clips: Option<PyReadonlyArray2<'_, f32>>,
        sample_rate: u32,
        episodes: Option<PathBuf>,
    ) -> PyResult<Self> {
        let cfg = EnvConfig::from_json(config_json).py_err()?;
        let (bank, pool) =
            clip_inputs(clips, class_ids, keep, num_classes, sample_rate).py_err()?;
        py.detach(move || {
            let split = cfg.split.clone();
            let scenes = build_scenes(&cfg, &split)?;
            let source = match episodes {
                Some(path) => {
                    let ds = Dataset::load(&path)?;
                    let origin = path.display().to_string();
                    if ds.split != split || ds.scene_seed != cfg.scenes.seed {
                        return Err(SimError::Dataset {
                            path,
                            reason: format!(
                                "made for split `{}` of scene seed {}, but the config asks for split `{split}` of scene seed {}",
                                ds.split, ds.scene_seed, cfg.scenes.seed
                            ),
                        });
                    }
                    EpisodeSource::Fixed(resolve_episodes(ds.episodes, &scenes, &origin)?)
                }
                None => EpisodeSource::Sample(pool),
            };
            let batch = Batch::new(cfg, scenes.clone(), Arc::new(bank), source, num_envs)?;
            Ok(PyBatch { batch: Mutex::new(batch), scenes })
        })
        .py_err()
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.lock().num_envs()
    }
    #[getter]
    fn num_classes(&self) -> usize {
        self.lock().num_classes()
    }
    #[getter]
    fn config_json(&self) -> String {
        self.lock().config().to_json()
    }

    /// [(name, shape, dtype, low, high)] of the observation sensors, in config order.
    fn specs(&self) -> Vec<(String, Vec<usize>, &'static str, f32, f32)> {
        self.lock()
            .specs()
            .map(|s| {
                let dt = match s.dtype {
                    DType::F32 => "float32",
                    DType::U8 => "uint8",
                };
                (s.name.clone(), s.shape.clone(), dt, s.low, s.high)
            })
            .collect()
    }

    /// Starts a new episode in every env (reseeding when `seed` is given); returns (obs, info).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
        let b = self.batch.get_mut().map_err(poisoned)?;
        py.detach(|| b.reset(seed)).py_err()?;
        Ok((self.obs(py)?, self.info(py)?))
    }

    /// Steps every env; returns (obs, reward, terminated, truncated, info).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<(
        Bound<'py, PyDict>,
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        Bound<'py, PyDict>,
    )> {
        let acts = actions.as_slice()?.to_vec();
        let b = self.batch.get_mut().map_err(poisoned)?;
        py.detach(|| b.step(&acts)).py_err()?;
        let obs = self.obs(py)?;
        let info = self.info(py)?;
        let b = self.lock();
        let i = b.info();
        Ok((
            obs,
            PyArray1::from_slice(py, &i.reward).into_any(),
            PyArray1::from_slice(py, &i.terminated).into_any(),
            PyArray1::from_slice(py, &i.truncated).into_any(),
            info,
        ))
    }

    /// The episode env `i` is playing, as JSON.
    /// The batch's resumable state (JSON): episodes, poses, counters, RNG positions.
    fn snapshot(&self, py: Python<'_>) -> String {
        py.detach(|| self.lock().snapshot())
    }

    /// Restores a `snapshot` of a batch of the same config and size.
    fn restore(&self, py: Python<'_>, state: &str) -> PyResult<()> {
        py.detach(|| self.lock().restore(state)).py_err()
    }

    fn episode_json(&self, i: usize) -> PyResult<String> {
        let b = self.lock();
        let ep = b.episode(i).py_err()?;
        serde_json::to_string(ep)
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))
    }

    /// Scene index of env `i`'s episode.
    fn scene_index(&self, i: usize) -> PyResult<usize> {
        self.lock().scene_index(i).py_err()
    }

    /// The scenes of the batch (shared, no copies).
    fn scenes(&self) -> Vec<PyScene> {
        self.scenes
            .iter()
            .map(|s| PyScene { inner: s.clone() })
            .collect()
    }
}

fn poisoned<T>(_: T) -> PyErr {
    pyo3::exceptions::PyRuntimeError::new_err(
        "the batch is unusable after a panic in a previous call",
    )
}

impl PyBatch {
    fn lock(&self) -> MutexGuard<'_, Batch> {
        self.batch.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let b = self.lock();
        let n = b.num_envs();
        for (spec, buf) in b.specs().zip(b.observations()) {
            let mut shape = vec![n];
            shape.extend(&spec.shape);
            let arr = match buf {
                ObsBuf::F32(v) => f32_array(py, v, &shape)?,
                ObsBuf::U8(v) => PyArray1::from_slice(py, v).reshape(shape)?.into_any(),
            };
            d.set_item(&spec.name, arr)?;
        }
        Ok(d)
    }

    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let b = self.lock();
        let i = b.info();
        let n = b.num_envs();
        let d = PyDict::new(py);
        macro_rules! put {
            ($($f:ident),*) => { $( d.set_item(stringify!($f), PyArray1::from_slice(py, &i.$f))?; )* };
        }
        put!(
            is_first,
            target_class,
            geodesic,
            on_target,
            collided,
            success,
            spl,
            sna,
            path_length,
            num_actions,
            collisions,
            scene_index,
            episode_id,
            step
        );
        d.set_item(
            "classes_present",
            f32_array(py, &i.classes_present, &[n, b.num_classes()])?,
        )?;
        Ok(d)
    }
}

/// Generates the scenes of a split (for pictures and inspection).
#[pyfunction]
fn scene_set(py: Python<'_>, config_json: &str, split: &str) -> PyResult<Vec<PyScene>> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    let scenes = py.detach(|| build_scenes(&cfg, split)).py_err()?;
    Ok(scenes.into_iter().map(|inner| PyScene { inner }).collect())
}

/// Samples `num` episodes of `split` and writes them as a gzip JSON dataset (atomically).
/// Returns the number of episodes per scene id.
#[pyfunction]
#[pyo3(signature = (config_json, split, num, seed, class_ids, keep, num_classes, sound_bank, sound_split, path))]
#[allow(clippy::too_many_arguments)]
fn generate_dataset<'py>(
    py: Python<'py>,
    config_json: &str,
    split: &str,
    num: usize,
    seed: u64,
    class_ids: PyReadonlyArray1<'_, i64>,
    keep: PyReadonlyArray1<'_, bool>,
    num_classes: usize,
    sound_bank: String,
    sound_split: String,
    path: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    let (_, pool) = clip_inputs(None, class_ids, keep, num_classes, 16000).py_err()?;
    let split = split.to_string();
    let ds = py
        .detach(|| -> crate::Result<Dataset> {
            let episodes = sample_in_split(&cfg, &split, None, num, seed, &pool)?;
            let ds = Dataset {
                version: 1,
                scene_set: cfg.scenes.name.clone(),
                scene_seed: cfg.scenes.seed,
                split: split.clone(),
                sound_bank,
                sound_split,
                seed,
                num_sources: cfg.episode.num_sources,
                min_spacing: cfg.episode.min_spacing,
                episodes,
            };
            ds.save(&path)?;
            Ok(ds)
        })
        .py_err()?;
    let d = PyDict::new(py);
    for ep in &ds.episodes {
        let c: usize = d
            .get_item(&ep.scene_id)?
            .map(|v| v.extract())
            .transpose()?
            .unwrap_or(0);
        d.set_item(&ep.scene_id, c + 1)?;
    }
    Ok(d)
}

/// Episodes of `split` spread round-robin over its scenes, or all on scene `scene` (an index
/// within the split).
fn sample_in_split(
    cfg: &EnvConfig,
    split: &str,
    scene: Option<usize>,
    num: usize,
    seed: u64,
    pool: &ClipPool,
) -> crate::Result<Vec<crate::episode::Episode>> {
    if num == 0 {
        return Err(SimError::argument("num", "expected at least 1 episode"));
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

/// Samples `num` episodes (as a JSON list) without writing a dataset: on scene index `scene`
/// of the split if given, else round-robin over its scenes.
#[pyfunction]
#[pyo3(signature = (config_json, split, num, seed, class_ids, keep, num_classes, scene=None))]
#[allow(clippy::too_many_arguments)]
fn sample_episodes_json(
    py: Python<'_>,
    config_json: &str,
    split: &str,
    num: usize,
    seed: u64,
    class_ids: PyReadonlyArray1<'_, i64>,
    keep: PyReadonlyArray1<'_, bool>,
    num_classes: usize,
    scene: Option<usize>,
) -> PyResult<String> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    let (_, pool) = clip_inputs(None, class_ids, keep, num_classes, 16000).py_err()?;
    let eps = py
        .detach(|| sample_in_split(&cfg, split, scene, num, seed, &pool))
        .py_err()?;
    serde_json::to_string(&eps)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))
}

/// Loads a dataset file; returns its JSON text (validated).
#[pyfunction]
fn load_dataset_json(py: Python<'_>, path: PathBuf) -> PyResult<String> {
    let ds = py.detach(|| Dataset::load(&path)).py_err()?;
    serde_json::to_string(&ds).map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))
}

/// Names of the registered sensors.
#[pyfunction]
fn sensor_names<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
    PyList::new(py, crate::sensors::SENSOR_NAMES)
}

/// Validates an env configuration (JSON); raises ConfigError naming the field.
#[pyfunction]
fn check_env_config(config_json: &str) -> PyResult<()> {
    EnvConfig::from_json(config_json).py_err().map(|_| ())
}

/// The default env configuration as JSON (every field, with its default).
#[pyfunction]
fn default_config_json() -> String {
    EnvConfig::default().to_json()
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyBatch>()?;
    m.add_function(wrap_pyfunction!(scene_set, m)?)?;
    m.add_function(wrap_pyfunction!(generate_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(load_dataset_json, m)?)?;
    m.add_function(wrap_pyfunction!(sample_episodes_json, m)?)?;
    m.add_function(wrap_pyfunction!(sensor_names, m)?)?;
    m.add_function(wrap_pyfunction!(default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(check_env_config, m)?)?;
    Ok(())
}
