//! The batch of environments, the sound bank, scene sets and episode datasets, for Python.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

use numpy::{
    IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use super::{json, IntoPy, PyScene};
use crate::batch::{
    build_scenes, episodes_per_scene, generate_dataset, sample_episodes, Batch, Info, ObsBuf,
};
use crate::config::EnvConfig;
use crate::episode::Dataset;
use crate::resources::ClipBank;
use crate::sensors::DType;
use crate::SimError;

/// A sound bank checked once by the core: class ids [N] (int64), optionally the clips
/// [N, 16000] float32 at 16 kHz (without them: labels only, enough to sample episodes).
#[pyclass(name = "SoundBank", module = "savn._sim", frozen)]
pub struct PySoundBank {
    inner: Arc<ClipBank>,
}

#[pymethods]
impl PySoundBank {
    #[new]
    #[pyo3(signature = (class_ids, num_classes, *, clips=None, sample_rate=16000))]
    fn new(
        py: Python<'_>,
        class_ids: PyReadonlyArray1<'_, i64>,
        num_classes: usize,
        clips: Option<PyReadonlyArray2<'_, f32>>,
        sample_rate: u32,
    ) -> PyResult<Self> {
        let ids = class_ids.as_slice()?.to_vec();
        let bank = match clips {
            None => ClipBank::labels(&ids, num_classes),
            Some(c) => {
                let shape = c.shape().to_vec();
                if shape[0] != ids.len() {
                    return Err(SimError::audio(
                        "clips",
                        format!(
                            "expected [{} clips, samples] (one per class id), got shape {shape:?}",
                            ids.len()
                        ),
                    ))
                    .py_err();
                }
                let data: Vec<f32> = c.as_array().iter().copied().collect();
                py.detach(|| ClipBank::new(data, shape[1], &ids, num_classes, sample_rate))
            }
        }
        .py_err()?;
        Ok(PySoundBank {
            inner: Arc::new(bank),
        })
    }

    #[getter]
    fn num_clips(&self) -> usize {
        self.inner.num_clips()
    }
    #[getter]
    fn num_classes(&self) -> usize {
        self.inner.num_classes()
    }
    /// Whether the bank holds samples (audio sensors need them).
    #[getter]
    fn has_samples(&self) -> bool {
        self.inner.has_samples()
    }
    fn __repr__(&self) -> String {
        format!(
            "SoundBank(clips={}, classes={}, samples={})",
            self.inner.num_clips(),
            self.inner.num_classes(),
            self.inner.has_samples()
        )
    }
}

/// N environments stepped in parallel in Rust (next-step autoreset).
#[pyclass(name = "BatchSim", module = "savn._sim")]
pub struct PyBatch {
    /// A Mutex makes the class Sync (sensor scratch is Send only); `&mut self` methods never
    /// contend, so locking costs nothing.
    batch: Mutex<Batch>,
}

type StepOut<'py> = (
    Bound<'py, PyDict>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyDict>,
);

#[pymethods]
impl PyBatch {
    /// `config_json`: the env section of a savn config as JSON. `bank`: the sound bank; `keep`:
    /// bool [N], the clips of the split episodes draw from. `episodes`: a dataset file to
    /// play instead of sampling on the fly; `sound_bank` and `sound_split` (the config's bank
    /// name and split kind), when given, must match the dataset's header.
    #[new]
    #[pyo3(signature = (config_json, num_envs, bank, keep, *, episodes=None, sound_bank=None, sound_split=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        config_json: &str,
        num_envs: i64,
        bank: &PySoundBank,
        keep: PyReadonlyArray1<'_, bool>,
        episodes: Option<PathBuf>,
        sound_bank: Option<String>,
        sound_split: Option<String>,
    ) -> PyResult<Self> {
        let cfg = EnvConfig::from_json(config_json).py_err()?;
        let max = crate::batch::MAX_NUM_ENVS;
        let num_envs = usize::try_from(num_envs)
            .ok()
            .filter(|n| (1..=max).contains(n))
            .ok_or_else(|| {
                SimError::argument(
                    "num_envs",
                    format!("expected 1..={max} envs, got {num_envs}"),
                )
            })
            .py_err()?;
        let keep = keep.as_slice()?.to_vec();
        let bank = bank.inner.clone();
        let sounds = sound_bank.as_deref().zip(sound_split.as_deref());
        let batch = super::run_long(py, || {
            Batch::from_config(cfg, bank, &keep, episodes.as_deref(), sounds, num_envs)
        })?;
        Ok(PyBatch {
            batch: Mutex::new(batch),
        })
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
                (
                    s.name.clone(),
                    s.shape.clone(),
                    dtype_name(s.dtype),
                    s.low,
                    s.high,
                )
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
        let (obs, info) = outputs(py, b)?;
        Ok((obs, info.0))
    }

    /// Steps every env; returns (obs, reward, terminated, truncated, info). The observation
    /// arrays are the batch's own buffers handed to numpy (no copy); the next step writes new
    /// ones, so they stay valid.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<StepOut<'py>> {
        let acts = actions.as_slice()?.to_vec();
        let b = self.batch.get_mut().map_err(poisoned)?;
        py.detach(|| b.step(&acts)).py_err()?;
        let (obs, (info, reward, terminated, truncated)) = outputs(py, b)?;
        Ok((obs, reward, terminated, truncated, info))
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
        json(self.lock().episode(i).py_err()?)
    }

    /// Scene index of env `i`'s episode.
    fn scene_index(&self, i: usize) -> PyResult<usize> {
        self.lock().scene_index(i).py_err()
    }

    /// The scenes of the batch (shared, no copies).
    fn scenes(&self) -> Vec<PyScene> {
        self.lock()
            .resources()
            .scenes
            .iter()
            .map(|s| PyScene::new(s.clone()))
            .collect()
    }

    /// Usage of the batch's own RIR cache (None without audio sensors): budget, used and
    /// peak bytes, entries, hits, misses, evictions.
    fn cache_stats<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        match self.lock().sensors().engine() {
            Some(e) => Ok(Some(super::acoustics::stats_dict(py, e)?)),
            None => Ok(None),
        }
    }
}

fn dtype_name(d: DType) -> &'static str {
    match d {
        DType::F32 => "float32",
        DType::U8 => "uint8",
    }
}

fn poisoned<T>(_: T) -> PyErr {
    super::to_py(SimError::Internal(
        "the batch is unusable after a panic in a previous call".into(),
    ))
}

impl PyBatch {
    fn lock(&self) -> MutexGuard<'_, Batch> {
        self.batch.lock().unwrap_or_else(|e| e.into_inner())
    }
}

type InfoOut<'py> = (
    Bound<'py, PyDict>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
);

/// The outputs of the last call: the observation buffers moved into numpy (no copy) as the
/// obs dict, and (info dict, reward, terminated, truncated).
fn outputs<'py>(py: Python<'py>, b: &mut Batch) -> PyResult<(Bound<'py, PyDict>, InfoOut<'py>)> {
    let n = b.num_envs();
    let c = b.num_classes();
    let shapes: Vec<(String, Vec<usize>)> = b
        .specs()
        .map(|s| {
            let mut shape = vec![n];
            shape.extend(&s.shape);
            (s.name.clone(), shape)
        })
        .collect();
    let obs = PyDict::new(py);
    for ((name, shape), buf) in shapes.into_iter().zip(b.take_observations()) {
        let arr = match buf {
            ObsBuf::F32(v) => v.into_pyarray(py).reshape(shape)?.into_any(),
            ObsBuf::U8(v) => v.into_pyarray(py).reshape(shape)?.into_any(),
        };
        obs.set_item(name, arr)?;
    }
    // The info arrays are a few hundred bytes each: copying them (and keeping the batch's
    // buffers) is cheaper than handing numpy a fresh allocation per array per step.
    let info: &Info = b.info();
    let d = PyDict::new(py);
    macro_rules! put {
        ($($f:ident),*) => { $( d.set_item(stringify!($f), PyArray1::from_slice(py, &info.$f))?; )* };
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
        PyArray1::from_slice(py, &info.classes_present).reshape([n, c])?,
    )?;
    Ok((
        obs,
        (
            d,
            PyArray1::from_slice(py, &info.reward).into_any(),
            PyArray1::from_slice(py, &info.terminated).into_any(),
            PyArray1::from_slice(py, &info.truncated).into_any(),
        ),
    ))
}

/// Generates the scenes of a split (for pictures and inspection).
#[pyfunction]
fn scene_set(py: Python<'_>, config_json: &str, split: &str) -> PyResult<Vec<PyScene>> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    let scenes = super::run_long(py, || build_scenes(&cfg, split))?;
    Ok(scenes.into_iter().map(PyScene::new).collect())
}

/// Samples `num` episodes of `split` from the clips of `bank` flagged in `keep` and writes
/// them as a gzip JSON dataset (atomically). Returns the number of episodes per scene id.
#[pyfunction]
#[pyo3(name = "generate_dataset", signature = (config_json, split, num, seed, bank, keep, path, *, sound_bank, sound_split))]
#[allow(clippy::too_many_arguments)]
fn generate_dataset_file<'py>(
    py: Python<'py>,
    config_json: &str,
    split: &str,
    num: usize,
    seed: u64,
    bank: &PySoundBank,
    keep: PyReadonlyArray1<'_, bool>,
    path: PathBuf,
    sound_bank: String,
    sound_split: String,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    let pool = bank.inner.pool(keep.as_slice()?).py_err()?;
    let counts = super::run_long(py, || -> crate::Result<_> {
        let ds = generate_dataset(&cfg, split, num, seed, &pool, &sound_bank, &sound_split)?;
        crate::util::check_interrupt()?; // nothing is written once interrupted
        ds.save(&path)?;
        Ok(episodes_per_scene(&ds.episodes))
    })?;
    let d = PyDict::new(py);
    for (scene, c) in counts {
        d.set_item(scene, c)?;
    }
    Ok(d)
}

/// Samples `num` episodes (as a JSON list) without writing a dataset: on scene index `scene`
/// of the split if given, else round-robin over its scenes.
#[pyfunction]
#[pyo3(signature = (config_json, split, num, seed, bank, keep, *, scene=None))]
#[allow(clippy::too_many_arguments)]
fn sample_episodes_json(
    py: Python<'_>,
    config_json: &str,
    split: &str,
    num: usize,
    seed: u64,
    bank: &PySoundBank,
    keep: PyReadonlyArray1<'_, bool>,
    scene: Option<usize>,
) -> PyResult<String> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    let pool = bank.inner.pool(keep.as_slice()?).py_err()?;
    let eps = super::run_long(py, || sample_episodes(&cfg, split, scene, num, seed, &pool))?;
    json(&eps)
}

/// Loads a dataset file; returns its JSON text (validated).
#[pyfunction]
fn load_dataset_json(py: Python<'_>, path: PathBuf) -> PyResult<String> {
    let ds = super::run_long(py, || Dataset::load(&path))?;
    json(&ds)
}

/// Names of the registered sensors.
#[pyfunction]
fn sensor_names<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
    PyList::new(py, crate::sensors::SENSOR_NAMES)
}

/// Validates an env configuration (JSON); raises ConfigError naming the field. Scene files
/// (`scenes.name: files`) are read and validated too, so a bad one is named when the config
/// is loaded rather than when an env is built.
#[pyfunction]
fn check_env_config(py: Python<'_>, config_json: &str) -> PyResult<()> {
    let cfg = EnvConfig::from_json(config_json).py_err()?;
    if cfg.scenes.is_files() {
        super::run_long(py, || cfg.scenes.load_files().map(|_| ()))?;
    }
    Ok(())
}

/// The default env configuration as JSON (every field, with its default).
#[pyfunction]
fn default_config_json() -> String {
    EnvConfig::default().to_json()
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySoundBank>()?;
    m.add_class::<PyBatch>()?;
    m.add_function(wrap_pyfunction!(scene_set, m)?)?;
    m.add_function(wrap_pyfunction!(generate_dataset_file, m)?)?;
    m.add_function(wrap_pyfunction!(load_dataset_json, m)?)?;
    m.add_function(wrap_pyfunction!(sample_episodes_json, m)?)?;
    m.add_function(wrap_pyfunction!(sensor_names, m)?)?;
    m.add_function(wrap_pyfunction!(default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(check_env_config, m)?)?;
    Ok(())
}
