//! Bindings of the renderer: `savn._sim.Renderer` (one scene, one camera) for notebooks,
//! tests, pictures and benchmarks. The batch env uses the `rgb` / `depth` / `semantic` sensors.

use std::sync::Arc;

use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use super::{IntoPy, PyScene};
use crate::sensors::SceneEntry;
use crate::vision::{
    Camera, FrameMut, RenderScratch, Renderer, VisionConfig, VisionScene, SEMANTIC_CLASSES,
};
use crate::SimError;

/// An egocentric RGB-D camera over one scene. `render` returns `rgb` uint8 [H, W, 3],
/// `depth` float32 [H, W] (planar metres, unclipped), `semantic` uint8 [H, W] (ids of
/// `semantic_classes()`), `material` uint8 [H, W] (material table index, 255 = none).
#[pyclass(name = "Renderer", module = "savn._sim", frozen)]
pub struct PyRenderer {
    entry: Arc<SceneEntry>,
    scene: VisionScene,
    renderer: Renderer,
}

struct Batch {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    semantic: Vec<u8>,
    material: Vec<u8>,
}

impl PyRenderer {
    fn render_batch(&self, cams: &[Camera], num_threads: usize) -> crate::Result<Batch> {
        let cfg = self.renderer.config();
        let px = cfg.width * cfg.height;
        let n = cams.len();
        let mut b = Batch {
            rgb: vec![0; n * px * 3],
            depth: vec![0.0; n * px],
            semantic: vec![0; n * px],
            material: vec![0; n * px],
        };
        let work = |b: &mut Batch| -> crate::Result<()> {
            b.rgb
                .par_chunks_mut(3 * px)
                .zip(b.depth.par_chunks_mut(px))
                .zip(b.semantic.par_chunks_mut(px))
                .zip(b.material.par_chunks_mut(px))
                .zip(cams.par_iter())
                .try_for_each_init(
                    RenderScratch::default,
                    |scratch, ((((rgb, d), s), m), cam)| {
                        let mut out = FrameMut {
                            rgb,
                            depth: d,
                            semantic: s,
                            material: m,
                        };
                        self.renderer.render(&self.scene, cam, scratch, &mut out)
                    },
                )
        };
        // A single frame needs no workers; 0 threads = one per core (rayon's default).
        let threads = if n <= 1 { 1 } else { num_threads };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| SimError::Internal(e.to_string()))?;
        pool.install(|| work(&mut b))?;
        Ok(b)
    }

    fn to_dict<'py>(
        &self,
        py: Python<'py>,
        b: Batch,
        n: Option<usize>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let cfg = self.renderer.config();
        let (h, w) = (cfg.height, cfg.width);
        let d = PyDict::new(py);
        match n {
            Some(n) => {
                d.set_item("rgb", b.rgb.into_pyarray(py).reshape([n, h, w, 3])?)?;
                d.set_item("depth", b.depth.into_pyarray(py).reshape([n, h, w])?)?;
                d.set_item("semantic", b.semantic.into_pyarray(py).reshape([n, h, w])?)?;
                d.set_item("material", b.material.into_pyarray(py).reshape([n, h, w])?)?;
            }
            None => {
                d.set_item("rgb", b.rgb.into_pyarray(py).reshape([h, w, 3])?)?;
                d.set_item("depth", b.depth.into_pyarray(py).reshape([h, w])?)?;
                d.set_item("semantic", b.semantic.into_pyarray(py).reshape([h, w])?)?;
                d.set_item("material", b.material.into_pyarray(py).reshape([h, w])?)?;
            }
        }
        Ok(d)
    }
}

#[pymethods]
impl PyRenderer {
    #[new]
    #[pyo3(signature = (scene, width=64, height=64, hfov_deg=90.0, camera_height=1.5))]
    fn new(
        scene: PyRef<'_, PyScene>,
        width: usize,
        height: usize,
        hfov_deg: f64,
        camera_height: f64,
    ) -> PyResult<PyRenderer> {
        let cfg = VisionConfig {
            width,
            height,
            hfov_deg,
            camera_height,
            ..VisionConfig::default()
        };
        let renderer = Renderer::new(&cfg).py_err()?;
        cfg.check_scene(&scene.inner.scene).py_err()?;
        Ok(PyRenderer {
            entry: scene.inner.clone(),
            scene: VisionScene::new(&scene.inner.scene),
            renderer,
        })
    }

    #[getter]
    fn width(&self) -> usize {
        self.renderer.config().width
    }
    #[getter]
    fn height(&self) -> usize {
        self.renderer.config().height
    }
    #[getter]
    fn hfov_deg(&self) -> f64 {
        self.renderer.config().hfov_deg
    }
    #[getter]
    fn camera_height(&self) -> f64 {
        self.renderer.config().camera_height
    }

    /// One frame from plan position (x, y), `heading` radians (0 faces +y, counter-clockwise)
    /// and camera height `z` (default: the renderer's camera height).
    #[pyo3(signature = (x, y, heading, z=None))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        x: f64,
        y: f64,
        heading: f64,
        z: Option<f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let cam = Camera {
            position: [x, y],
            z: z.unwrap_or(self.renderer.config().camera_height),
            heading,
        };
        let b = py.detach(|| self.render_batch(&[cam], 1)).py_err()?;
        self.to_dict(py, b, None)
    }

    /// N frames from float64 arrays `x`, `y`, `heading` (length N) at the renderer's camera
    /// height, rendered in parallel on `num_threads` threads (0 = one per core): [N, ...] arrays.
    #[pyo3(signature = (x, y, heading, num_threads=0))]
    fn render_many<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray1<'py, f64>,
        y: PyReadonlyArray1<'py, f64>,
        heading: PyReadonlyArray1<'py, f64>,
        num_threads: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (x, y, h) = (x.as_slice()?, y.as_slice()?, heading.as_slice()?);
        if x.len() != y.len() || x.len() != h.len() {
            return Err(SimError::vision(
                "poses",
                format!(
                    "expected x, y and heading of one length, got {}, {} and {}",
                    x.len(),
                    y.len(),
                    h.len()
                ),
            ))
            .py_err();
        }
        let z = self.renderer.config().camera_height;
        let cams: Vec<Camera> = (0..x.len())
            .map(|k| Camera {
                position: [x[k], y[k]],
                z,
                heading: h[k],
            })
            .collect();
        let n = cams.len();
        let b = py
            .detach(|| self.render_batch(&cams, num_threads))
            .py_err()?;
        self.to_dict(py, b, Some(n))
    }

    fn __repr__(&self) -> String {
        let c = self.renderer.config();
        format!(
            "Renderer(scene={:?}, {}x{}, hfov_deg={}, camera_height={})",
            self.entry.scene.id, c.width, c.height, c.hfov_deg, c.camera_height
        )
    }
}

/// Names of the semantic classes (index = pixel value of `semantic`).
#[pyfunction]
fn vision_semantic_classes() -> Vec<&'static str> {
    SEMANTIC_CLASSES.to_vec()
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRenderer>()?;
    m.add_function(wrap_pyfunction!(vision_semantic_classes, m)?)?;
    Ok(())
}
