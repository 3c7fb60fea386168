//! Bindings of the acoustic engine: one-off RIRs and mixtures between points, spectrograms,
//! audio-field maps, ITDs, and a renderer over node poses (an [`Engine`] of its own, cached,
//! parallel on its own pool, GIL released).

use std::sync::Arc;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::{IntoPy, PyScene, MAX_OUTPUT_BYTES};
use crate::acoustics::engine::{energy_field, line_of_sight_itd};
use crate::acoustics::{AudioConfig, AudioOutput, Engine, PoseRequest};
use crate::dsp::{Plans, SPEC_F, SPEC_T, WAVE_LEN};
use crate::resources::ClipBank;
use crate::SimError;

fn audio_config(config_json: Option<&str>) -> crate::Result<AudioConfig> {
    let cfg: AudioConfig = match config_json {
        None => AudioConfig::default(),
        Some(t) => serde_json::from_str(t)
            .map_err(|e| SimError::config("audio", format!("invalid audio config: {e}")))?,
    };
    cfg.check()?;
    Ok(cfg)
}

fn point(name: &str, p: (f64, f64, f64)) -> crate::Result<[f64; 3]> {
    let v = [p.0, p.1, p.2];
    if v.iter().any(|x| !x.is_finite()) {
        return Err(SimError::argument(
            name,
            format!("expected finite coordinates, got {v:?}"),
        ));
    }
    Ok(v)
}

/// A finite point within `MAX_EXTENT` metres of `scene`'s plan (and of its floor and ceiling):
/// the acoustic paths of a point far outside any scene would only be huge delays.
fn near(scene: &crate::scene::Scene, name: &str, v: [f64; 3]) -> crate::Result<[f64; 3]> {
    let m = crate::scene::MAX_EXTENT;
    let (lo, hi) = scene.bounds();
    let ok = v[0] >= lo[0] - m
        && v[0] <= hi[0] + m
        && v[1] >= lo[1] - m
        && v[1] <= hi[1] + m
        && v[2] >= -m
        && v[2] <= scene.ceiling_height + m;
    if !ok {
        return Err(SimError::argument(
            name,
            format!(
                "{v:?} is more than {m} m outside scene `{}` ({lo:?} .. {hi:?}); expected a point \
                 in or near the scene",
                scene.id
            ),
        ));
    }
    Ok(v)
}

fn heading(name: &str, h: f64) -> crate::Result<f64> {
    if !h.is_finite() {
        return Err(SimError::argument(
            name,
            format!("expected a finite angle in radians, got {h}"),
        ));
    }
    Ok(h)
}

/// Binaural [2, L] (or omni [1, L]) RIR from `source_xyz` to `receiver_xyz` at `heading_rad`.
#[pyfunction]
#[pyo3(signature = (scene, source_xyz, receiver_xyz, heading_rad, binaural=true, config_json=None))]
fn acoustics_rir<'py>(
    py: Python<'py>,
    scene: &PyScene,
    source_xyz: (f64, f64, f64),
    receiver_xyz: (f64, f64, f64),
    heading_rad: f64,
    binaural: bool,
    config_json: Option<&str>,
) -> PyResult<Bound<'py, numpy::PyArray2<f32>>> {
    let cfg = audio_config(config_json).py_err()?;
    let sc = &scene.inner.scene;
    let s = point("source_xyz", source_xyz)
        .and_then(|v| near(sc, "source_xyz", v))
        .py_err()?;
    let r = point("receiver_xyz", receiver_xyz)
        .and_then(|v| near(sc, "receiver_xyz", v))
        .py_err()?;
    let h = heading("heading_rad", heading_rad).py_err()?;
    let out = super::run_long(py, || scene.points().rir(&cfg, s, r, binaural.then_some(h)))?;
    let (ch, len) = (out.len(), out[0].len());
    let flat: Vec<f32> = out.into_iter().flatten().collect();
    PyArray1::from_vec(py, flat).reshape([ch, len])
}

/// Mean over sources of clip (*) RIR, first second kept: [2, 16000] (or [1, 16000]).
#[pyfunction]
#[pyo3(signature = (scene, sources_xyz, clips, receiver_xyz, heading_rad, binaural=true, sample_rate=16000, config_json=None))]
#[allow(clippy::too_many_arguments)]
fn acoustics_mix<'py>(
    py: Python<'py>,
    scene: &PyScene,
    sources_xyz: PyReadonlyArray2<'py, f64>,
    clips: PyReadonlyArray2<'py, f32>,
    receiver_xyz: (f64, f64, f64),
    heading_rad: f64,
    binaural: bool,
    sample_rate: u32,
    config_json: Option<&str>,
) -> PyResult<Bound<'py, numpy::PyArray2<f32>>> {
    let cfg = audio_config(config_json).py_err()?;
    let sh = sources_xyz.shape().to_vec();
    if sh[1] != 3 {
        return Err(SimError::argument(
            "sources_xyz",
            format!("expected shape [S, 3], got {sh:?}"),
        ))
        .py_err();
    }
    let srcs: Vec<[f64; 3]> = sources_xyz
        .as_array()
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2]])
        .collect();
    for (i, v) in srcs.iter().enumerate() {
        point(&format!("sources_xyz[{i}]"), (v[0], v[1], v[2]))
            .and_then(|v| near(&scene.inner.scene, &format!("sources_xyz[{i}]"), v))
            .py_err()?;
    }
    let clip_len = clips.shape()[1];
    let clip_data: Vec<f32> = clips.as_array().iter().copied().collect();
    let r = point("receiver_xyz", receiver_xyz)
        .and_then(|v| near(&scene.inner.scene, "receiver_xyz", v))
        .py_err()?;
    let h = heading("heading_rad", heading_rad).py_err()?;
    let out = super::run_long(py, || {
        let ids = vec![0i64; clip_data.len() / clip_len.max(1)];
        let bank = ClipBank::new(clip_data, clip_len, &ids, 1, sample_rate)?;
        scene
            .points()
            .mix(&cfg, &srcs, &bank, r, binaural.then_some(h))
    })?;
    let n = out.len() / WAVE_LEN;
    PyArray1::from_vec(py, out).reshape([n, WAVE_LEN])
}

/// The [C, 65, 26] spectrogram of a [C, 16000] float32 waveform.
#[pyfunction]
fn acoustics_spectrogram<'py>(
    py: Python<'py>,
    waveform: PyReadonlyArray2<'py, f32>,
) -> PyResult<Bound<'py, numpy::PyArray3<f32>>> {
    let sh = waveform.shape().to_vec();
    if sh[1] != WAVE_LEN {
        return Err(SimError::audio(
            "waveform",
            format!("expected shape [channels, {WAVE_LEN}] (1 s at 16 kHz), got {sh:?}"),
        ))
        .py_err();
    }
    let data: Vec<f32> = waveform.as_array().iter().copied().collect();
    let out = py
        .detach(|| {
            let plans = Plans::new(WAVE_LEN, 1);
            plans.spectrograms(&data, &mut plans.scratch())
        })
        .py_err()?;
    PyArray1::from_vec(py, out).reshape([sh[0], SPEC_F, SPEC_T])
}

/// Energy at every node (omni, band average, linear) for a source at `source_xyz`.
#[pyfunction]
#[pyo3(signature = (scene, source_xyz, config_json=None))]
fn acoustics_field<'py>(
    py: Python<'py>,
    scene: &PyScene,
    source_xyz: (f64, f64, f64),
    config_json: Option<&str>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let cfg = audio_config(config_json).py_err()?;
    let s = point("source_xyz", source_xyz)
        .and_then(|v| near(&scene.inner.scene, "source_xyz", v))
        .py_err()?;
    let entry = scene.inner.clone();
    let out = super::run_long(py, || energy_field(&entry, &cfg, s))?;
    Ok(PyArray1::from_vec(py, out))
}

/// Woodworth's ITD (seconds, right ear behind left) along the straight line from a source to
/// a head facing `heading_rad`.
#[pyfunction]
fn acoustics_line_of_sight_itd(
    source_xyz: (f64, f64, f64),
    receiver_xyz: (f64, f64, f64),
    heading_rad: f64,
    head_radius: f64,
) -> PyResult<f64> {
    let s = point("source_xyz", source_xyz).py_err()?;
    let r = point("receiver_xyz", receiver_xyz).py_err()?;
    let h = heading("heading_rad", heading_rad).py_err()?;
    line_of_sight_itd(s, r, h, head_radius).py_err()
}

/// A batch renderer over node poses: the per-step audio of the batch env without the env.
#[pyclass(name = "AudioRenderer", module = "savn._sim", frozen)]
struct PyAudioRenderer {
    engine: Engine,
    pool: rayon::ThreadPool,
    source_height: f64,
}

#[pymethods]
impl PyAudioRenderer {
    #[new]
    #[pyo3(signature = (scenes, clips, config_json=None, num_threads=1, source_height=1.5))]
    fn new(
        py: Python<'_>,
        scenes: Vec<PyRef<'_, PyScene>>,
        clips: PyReadonlyArray2<'_, f32>,
        config_json: Option<&str>,
        num_threads: usize,
        source_height: f64,
    ) -> PyResult<Self> {
        let cfg = audio_config(config_json).py_err()?;
        let clip_len = clips.shape()[1];
        let data: Vec<f32> = clips.as_array().iter().copied().collect();
        let ids = vec![0i64; clips.shape()[0]];
        let entries = scenes.iter().map(|s| s.inner.clone()).collect();
        let engine = py
            .detach(|| {
                let bank = ClipBank::new(data, clip_len, &ids, 1, cfg.sample_rate)?;
                Engine::new(&cfg, entries, Arc::new(bank))
            })
            .py_err()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(num_threads)
            .build()
            .map_err(|e| SimError::config("num_threads", e.to_string()))
            .py_err()?;
        Ok(PyAudioRenderer {
            engine,
            pool,
            source_height,
        })
    }

    /// Renders N poses. `scene` [N], `receiver` [N] node ids, `heading` [N] (0..3),
    /// `source_nodes` / `clip_ids` [N, S], `target` [N]; `output` is "audio", "audio_target"
    /// or "waveform". Returns [N, 2, 65, 26] or [N, 2, 16000] float32 as a flat array.
    #[pyo3(signature = (scene, receiver, heading, source_nodes, clip_ids, target, output="audio"))]
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        scene: PyReadonlyArray1<'py, u32>,
        receiver: PyReadonlyArray1<'py, u32>,
        heading: PyReadonlyArray1<'py, u8>,
        source_nodes: PyReadonlyArray2<'py, u32>,
        clip_ids: PyReadonlyArray2<'py, u32>,
        target: PyReadonlyArray1<'py, u32>,
        output: &str,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let n = receiver.len();
        for (name, len) in [
            ("scene", scene.len()),
            ("heading", heading.len()),
            ("target", target.len()),
            ("source_nodes", source_nodes.shape()[0]),
            ("clip_ids", clip_ids.shape()[0]),
        ] {
            if len != n {
                return Err(SimError::argument(
                    name,
                    format!("expected {n} rows (one per pose), got {len}"),
                ))
                .py_err();
            }
        }
        if clip_ids.shape() != source_nodes.shape() {
            return Err(SimError::argument(
                "clip_ids",
                format!(
                    "expected the shape of source_nodes {:?}, got {:?}",
                    source_nodes.shape(),
                    clip_ids.shape()
                ),
            ))
            .py_err();
        }
        let output = AudioOutput::parse(output)
            .ok_or_else(|| {
                SimError::argument(
                    "output",
                    format!("expected audio, audio_target or waveform, got {output:?}"),
                )
            })
            .py_err()?;
        if let Some((i, &h)) = heading.as_slice()?.iter().enumerate().find(|(_, &h)| h > 3) {
            return Err(SimError::argument(
                "heading",
                format!("expected headings in 0..=3, got {h} at row {i}"),
            ))
            .py_err();
        }
        let bytes = n.saturating_mul(output.floats()).saturating_mul(4);
        if bytes > MAX_OUTPUT_BYTES {
            return Err(SimError::argument(
                "receiver",
                format!(
                    "{n} poses need {:.1} GiB of output; expected at most {} GiB per call \
                     (render in chunks)",
                    bytes as f64 / f64::from(1u32 << 30),
                    MAX_OUTPUT_BYTES >> 30
                ),
            ))
            .py_err();
        }
        let (sn, ci) = (source_nodes.as_array(), clip_ids.as_array());
        let (sc, rc, hd, tg) = (
            scene.as_array(),
            receiver.as_array(),
            heading.as_array(),
            target.as_array(),
        );
        let poses: Vec<PoseRequest> = (0..n)
            .map(|i| PoseRequest {
                scene: sc[i] as usize,
                receiver_node: rc[i],
                heading: hd[i],
                sources: sn
                    .row(i)
                    .iter()
                    .copied()
                    .zip(ci.row(i).iter().copied())
                    .collect(),
                target: tg[i] as usize,
            })
            .collect();
        let out = super::run_long(py, || {
            let mut out = vec![0f32; n * output.floats()];
            self.pool.install(|| {
                self.engine
                    .render_many(&poses, self.source_height, output, &mut out)
            })?;
            Ok(out)
        })?;
        Ok(PyArray1::from_vec(py, out))
    }

    /// Binaural [2, L] RIR between nodes (through the cache).
    fn rir<'py>(
        &self,
        py: Python<'py>,
        scene: usize,
        source_node: u32,
        receiver_node: u32,
        heading: u8,
    ) -> PyResult<Bound<'py, numpy::PyArray2<f32>>> {
        if heading > 3 {
            return Err(SimError::argument(
                "heading",
                format!("expected 0..=3, got {heading}"),
            ))
            .py_err();
        }
        let out = super::run_long(py, || {
            self.engine.rir_between_nodes(
                scene,
                source_node,
                receiver_node,
                heading,
                self.source_height,
            )
        })?;
        let len = out[0].len();
        let flat: Vec<f32> = out.into_iter().flatten().collect();
        PyArray1::from_vec(py, flat).reshape([2, len])
    }

    /// Cache usage: budget, used and peak bytes, entries, hits, misses, evictions.
    fn cache_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_dict(py, &self.engine)
    }
}

/// Writes the bake of one scene (`acoustics::bake::BakeWriter`): `step(k)` traces and writes
/// the next k sources (interruptible), `finish()` renames the complete file into place; a
/// writer dropped unfinished removes its temporary file.
#[pyclass(name = "BakeWriter", module = "savn._sim", unsendable)]
pub struct PyBakeWriter {
    inner: Option<crate::acoustics::bake::BakeWriter>,
}

impl PyBakeWriter {
    fn writer(&mut self) -> PyResult<&mut crate::acoustics::bake::BakeWriter> {
        self.inner
            .as_mut()
            .ok_or_else(|| SimError::argument("bake", "this writer has finished"))
            .py_err()
    }
}

#[pymethods]
impl PyBakeWriter {
    #[new]
    #[pyo3(signature = (scene, audio_json, source_height, dir))]
    fn new(
        py: Python<'_>,
        scene: PyRef<'_, PyScene>,
        audio_json: &str,
        source_height: f64,
        dir: std::path::PathBuf,
    ) -> PyResult<Self> {
        let cfg = audio_config(Some(audio_json)).py_err()?;
        let entry = scene.inner.clone();
        let w = py
            .detach(|| crate::acoustics::bake::BakeWriter::new(entry, &cfg, source_height, &dir))
            .py_err()?;
        Ok(PyBakeWriter { inner: Some(w) })
    }

    /// The final path of the bake.
    #[getter]
    fn path(&mut self) -> PyResult<std::path::PathBuf> {
        Ok(self.writer()?.path().to_path_buf())
    }

    /// A complete bake of this key was already there (nothing to trace).
    #[getter]
    fn existed(&mut self) -> PyResult<bool> {
        Ok(self.writer()?.existed())
    }

    /// Sources to trace in all (0 when the bake existed).
    #[getter]
    fn total(&mut self) -> PyResult<usize> {
        Ok(self.writer()?.total())
    }

    #[getter]
    fn done(&mut self) -> PyResult<usize> {
        Ok(self.writer()?.done())
    }

    /// Bytes of the complete file.
    #[getter]
    fn file_bytes(&mut self) -> PyResult<u64> {
        Ok(self.writer()?.file_bytes())
    }

    /// Traces and writes the next `k` sources; returns how many (0 when all are done).
    fn step(&mut self, py: Python<'_>, k: usize) -> PyResult<usize> {
        let w = self.writer()?;
        super::run_long(py, || w.step(k))
    }

    /// Renames the complete bake into place; returns its path.
    fn finish(&mut self, py: Python<'_>) -> PyResult<std::path::PathBuf> {
        let w = self
            .inner
            .take()
            .ok_or_else(|| SimError::argument("bake", "this writer has finished"))
            .py_err()?;
        py.detach(|| w.finish()).py_err()
    }

    /// Drops the writer now (removing an unfinished temporary file).
    fn close(&mut self) {
        self.inner = None;
    }
}

/// Where the bake of `scene` for these audio settings and source height lives under `dir`,
/// and whether it is there: `(path, exists)`.
#[pyfunction]
fn bake_path(
    py: Python<'_>,
    scene: PyRef<'_, PyScene>,
    audio_json: &str,
    source_height: f64,
    dir: std::path::PathBuf,
) -> PyResult<(std::path::PathBuf, bool)> {
    let cfg = audio_config(Some(audio_json)).py_err()?;
    let entry = scene.inner.clone();
    py.detach(|| crate::acoustics::bake::bake_path(&entry, &cfg, source_height, &dir))
        .py_err()
}

/// An engine's cache counters as a dict.
pub(crate) fn stats_dict<'py>(py: Python<'py>, e: &Engine) -> PyResult<Bound<'py, PyDict>> {
    let s = e.cache_stats();
    let d = PyDict::new(py);
    d.set_item("budget_bytes", s.budget_bytes)?;
    d.set_item("used_bytes", s.used_bytes)?;
    d.set_item("peak_bytes", s.peak_bytes)?;
    d.set_item("entries", s.entries)?;
    d.set_item("hits", s.hits)?;
    d.set_item("misses", s.misses)?;
    d.set_item("evictions", s.evictions)?;
    d.set_item("baked_traces", e.baked_traces())?;
    // What fills the budget: `<kind>_entries` / `<kind>_bytes` per kind of value.
    let usage = e.cache_usage();
    for (name, (entries, bytes)) in crate::acoustics::engine::CACHE_KINDS.iter().zip(usage) {
        d.set_item(format!("{name}_entries"), entries)?;
        d.set_item(format!("{name}_bytes"), bytes)?;
    }
    Ok(d)
}

pub(crate) fn register(m: &Bound<PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(acoustics_rir, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_mix, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_spectrogram, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_field, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_line_of_sight_itd, m)?)?;
    m.add_class::<PyAudioRenderer>()?;
    m.add_class::<PyBakeWriter>()?;
    m.add_function(wrap_pyfunction!(bake_path, m)?)?;
    Ok(())
}
