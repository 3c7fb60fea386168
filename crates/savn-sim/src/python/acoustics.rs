//! Bindings of the acoustic engine: one-off RIRs and mixtures between points, spectrograms,
//! audio-field maps, and a batch renderer over node poses (cached, parallel, GIL released).

use std::sync::Arc;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use super::{IntoPy, PyScene};
use crate::acoustics::engine::{energy_field, mix_points, rir_points, Engine, Mixture, RirRequest};
use crate::acoustics::AudioConfig;
use crate::dsp::{Plans, SPEC_F, SPEC_LEN, SPEC_T, WAVE_LEN};
use crate::episode::Source;
use crate::sensors::{ClipBank, SceneEntry};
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
    let s = point("source_xyz", source_xyz).py_err()?;
    let r = point("receiver_xyz", receiver_xyz).py_err()?;
    let h = heading("heading_rad", heading_rad).py_err()?;
    let entry = scene.inner.clone();
    let out = py
        .detach(|| rir_points(&entry.scene, &cfg, s, r, binaural.then_some(h)))
        .py_err()?;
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
    if sample_rate != cfg.sample_rate {
        return Err(SimError::audio(
            "sample_rate",
            format!(
                "expected clips at {} Hz, got {sample_rate}",
                cfg.sample_rate
            ),
        ))
        .py_err();
    }
    let sh = sources_xyz.shape().to_vec();
    if sh.len() != 2 || sh[1] != 3 {
        return Err(SimError::argument(
            "sources_xyz",
            format!("expected shape [S, 3], got {sh:?}"),
        ))
        .py_err();
    }
    let ch = clips.shape().to_vec();
    if ch.len() != 2 || ch[0] != sh[0] || ch[1] != WAVE_LEN {
        return Err(SimError::audio(
            "clips",
            format!(
                "expected shape [{}, {WAVE_LEN}] (one 1 s clip per source), got {ch:?}",
                sh[0]
            ),
        ))
        .py_err();
    }
    let srcs: Vec<[f64; 3]> = sources_xyz
        .as_array()
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2]])
        .collect();
    let clip_data: Vec<f32> = clips.as_array().iter().copied().collect();
    let r = point("receiver_xyz", receiver_xyz).py_err()?;
    let h = heading("heading_rad", heading_rad).py_err()?;
    let entry = scene.inner.clone();
    let out = py
        .detach(|| {
            let cl: Vec<&[f32]> = clip_data.chunks(WAVE_LEN).collect();
            mix_points(&entry.scene, &cfg, &srcs, &cl, r, binaural.then_some(h))
        })
        .py_err()?;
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
    if sh[1] != WAVE_LEN || sh[0] == 0 {
        return Err(SimError::audio(
            "waveform",
            format!("expected shape [channels, {WAVE_LEN}] (1 s at 16 kHz), got {sh:?}"),
        ))
        .py_err();
    }
    let data: Vec<f32> = waveform.as_array().iter().copied().collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(SimError::audio(
            "waveform",
            format!("expected finite samples, got {} at {i}", data[i]),
        ))
        .py_err();
    }
    let out = py
        .detach(|| -> crate::Result<Vec<f32>> {
            let plans = Plans::new(WAVE_LEN, 1);
            let mut s = plans.scratch();
            let mut out = vec![0f32; sh[0] * SPEC_LEN];
            for c in 0..sh[0] {
                plans.spectrogram(
                    &data[c * WAVE_LEN..(c + 1) * WAVE_LEN],
                    &mut out[c * SPEC_LEN..(c + 1) * SPEC_LEN],
                    &mut s,
                )?;
            }
            Ok(out)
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
    let s = point("source_xyz", source_xyz).py_err()?;
    let entry = scene.inner.clone();
    let out = py.detach(|| energy_field(&entry, &cfg, s)).py_err()?;
    Ok(PyArray1::from_vec(py, out))
}

/// A batch renderer over node poses: the per-step audio of the batch env without the env.
#[pyclass(name = "AudioRenderer", module = "savn._sim", frozen)]
struct PyAudioRenderer {
    scenes: Vec<Arc<SceneEntry>>,
    engine: Arc<Engine>,
    pool: rayon::ThreadPool,
    source_height: f64,
}

#[pymethods]
impl PyAudioRenderer {
    #[new]
    #[pyo3(signature = (scenes, clips, config_json=None, num_threads=1, source_height=1.5))]
    fn new(
        scenes: Vec<PyRef<'_, PyScene>>,
        clips: PyReadonlyArray2<'_, f32>,
        config_json: Option<&str>,
        num_threads: usize,
        source_height: f64,
    ) -> PyResult<Self> {
        let cfg = audio_config(config_json).py_err()?;
        let sh = clips.shape().to_vec();
        if sh[0] == 0 || sh[1] != WAVE_LEN {
            return Err(SimError::audio(
                "clips",
                format!("expected shape [num_clips, {WAVE_LEN}], got {sh:?}"),
            ))
            .py_err();
        }
        if scenes.is_empty() {
            return Err(SimError::argument("scenes", "expected at least one scene")).py_err();
        }
        let bank = ClipBank {
            clips: clips.as_array().iter().copied().collect(),
            clip_len: WAVE_LEN,
            class_of_clip: vec![0; sh[0]],
            num_classes: 1,
            sample_rate: cfg.sample_rate,
        };
        let engine = Arc::new(Engine::new(&cfg, scenes.len(), Arc::new(bank)).py_err()?);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(num_threads)
            .build()
            .map_err(|e| SimError::config("num_threads", e.to_string()))
            .py_err()?;
        Ok(PyAudioRenderer {
            scenes: scenes.iter().map(|s| s.inner.clone()).collect(),
            engine,
            pool,
            source_height,
        })
    }

    /// Renders N poses. `scene` [N], `receiver` [N] node ids, `heading` [N] (0..3),
    /// `source_nodes` / `clip_ids` [N, S], `target` [N]; `output` is "audio", "audio_target"
    /// or "waveform". Returns [N, 2, 65, 26] or [N, 2, 16000] float32.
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
        let s = source_nodes.shape()[1];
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
        if clip_ids.shape()[1] != s {
            return Err(SimError::argument(
                "clip_ids",
                format!("expected shape [{n}, {s}], got {:?}", clip_ids.shape()),
            ))
            .py_err();
        }
        let (mixture, spec) = match output {
            "audio" => (Mixture::All, true),
            "audio_target" => (Mixture::Target, true),
            "waveform" => (Mixture::All, false),
            o => {
                return Err(SimError::argument(
                    "output",
                    format!("expected audio, audio_target or waveform, got {o:?}"),
                ))
                .py_err()
            }
        };
        let sc: Vec<u32> = scene.as_array().to_vec();
        let rc: Vec<u32> = receiver.as_array().to_vec();
        let hd: Vec<u8> = heading.as_array().to_vec();
        let tg: Vec<u32> = target.as_array().to_vec();
        let sn: Vec<u32> = source_nodes.as_array().iter().copied().collect();
        let ci: Vec<u32> = clip_ids.as_array().iter().copied().collect();
        // Validate everything before the parallel work.
        for i in 0..n {
            let Some(e) = self.scenes.get(sc[i] as usize) else {
                return Err(SimError::argument(
                    "scene",
                    format!(
                        "expected scene indices < {}, got {}",
                        self.scenes.len(),
                        sc[i]
                    ),
                ))
                .py_err();
            };
            e.graph.check_node(rc[i], "receiver").py_err()?;
            for k in 0..s {
                e.graph.check_node(sn[i * s + k], "source_nodes").py_err()?;
            }
        }
        let per = if spec { 2 * SPEC_LEN } else { 2 * WAVE_LEN };
        let out = py
            .detach(|| -> crate::Result<Vec<f32>> {
                let mut out = vec![0f32; n * per];
                self.pool.install(|| {
                    out.par_chunks_mut(per).enumerate().try_for_each_init(
                        || (self.engine.plans.scratch(), vec![0f32; 2 * WAVE_LEN]),
                        |(dsp, wave), (i, o)| {
                            let e = &self.scenes[sc[i] as usize];
                            let sources: Vec<Source> = (0..s)
                                .map(|k| {
                                    let (node, clip) = (sn[i * s + k], ci[i * s + k]);
                                    Source::on_node(&e.graph, node, self.source_height, 0, clip)
                                })
                                .collect();
                            let w: &mut [f32] = if spec { wave } else { o };
                            self.engine.step_waveform(
                                sc[i] as usize,
                                e,
                                &sources,
                                tg[i] as usize,
                                rc[i],
                                hd[i],
                                mixture,
                                dsp,
                                w,
                            )?;
                            if spec {
                                for ear in 0..2 {
                                    self.engine.plans.spectrogram(
                                        &wave[ear * WAVE_LEN..(ear + 1) * WAVE_LEN],
                                        &mut o[ear * SPEC_LEN..(ear + 1) * SPEC_LEN],
                                        dsp,
                                    )?;
                                }
                            }
                            Ok(())
                        },
                    )
                })?;
                Ok(out)
            })
            .py_err()?;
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
        let e = self
            .scenes
            .get(scene)
            .ok_or_else(|| {
                SimError::argument(
                    "scene",
                    format!(
                        "expected a scene index < {}, got {scene}",
                        self.scenes.len()
                    ),
                )
            })
            .py_err()?;
        e.graph.check_node(source_node, "source_node").py_err()?;
        e.graph
            .check_node(receiver_node, "receiver_node")
            .py_err()?;
        let p = e.graph.position(source_node);
        let req = RirRequest {
            scene,
            source: [p[0], p[1], self.source_height],
            receiver_node,
            heading,
        };
        let out = py.detach(|| self.engine.rir(e, &req)).py_err()?;
        let len = out[0].len();
        let flat: Vec<f32> = out.into_iter().flatten().collect();
        PyArray1::from_vec(py, flat).reshape([2, len])
    }

    /// Cache usage: budget, used and peak bytes, entries, hits, misses, evictions.
    fn cache_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.engine.cache_stats();
        let d = PyDict::new(py);
        d.set_item("budget_bytes", s.budget_bytes)?;
        d.set_item("used_bytes", s.used_bytes)?;
        d.set_item("peak_bytes", s.peak_bytes)?;
        d.set_item("entries", s.entries)?;
        d.set_item("hits", s.hits)?;
        d.set_item("misses", s.misses)?;
        d.set_item("evictions", s.evictions)?;
        Ok(d)
    }
}

pub(crate) fn register(m: &Bound<PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(acoustics_rir, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_mix, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_spectrogram, m)?)?;
    m.add_function(wrap_pyfunction!(acoustics_field, m)?)?;
    m.add_class::<PyAudioRenderer>()?;
    Ok(())
}
