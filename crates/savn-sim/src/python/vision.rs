//! Bindings of the renderer: `savn._sim.Renderer` (one scene, one camera) for notebooks,
//! tests, pictures and benchmarks. The batch env uses the `rgb` / `depth` / `semantic` sensors.

use std::sync::{Arc, Mutex};

use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::{to_py, IntoPy, PyScene};
use crate::resources::SceneEntry;
use crate::vision::{
    render_many, Camera, FrameMut, Renderer, VisionConfig, VisionScene, SEMANTIC_CLASSES,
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
    /// Worker pools by thread count, built on first use and kept (not one per call).
    pools: Mutex<Vec<(usize, Arc<rayon::ThreadPool>)>>,
}

struct Batch {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    semantic: Vec<u8>,
    material: Vec<u8>,
}

impl PyRenderer {
    fn render_batch(&self, cams: &[Camera], num_threads: usize) -> crate::Result<Batch> {
        let px = self.renderer.config().width * self.renderer.config().height;
        let n = cams.len();
        let mut b = Batch {
            rgb: vec![0; n * px * 3],
            depth: vec![0.0; n * px],
            semantic: vec![0; n * px],
            material: vec![0; n * px],
        };
        let mut out = FrameMut {
            rgb: &mut b.rgb,
            depth: &mut b.depth,
            semantic: &mut b.semantic,
            material: &mut b.material,
        };
        self.render_into(cams, num_threads, &mut out)?;
        Ok(b)
    }

    /// Renders frame k of `cams` into the k-th frame-sized chunk of each buffer of `out`, on
    /// this renderer's pool of `num_threads` workers (0 = one per core).
    fn render_into(
        &self,
        cams: &[Camera],
        num_threads: usize,
        out: &mut FrameMut<'_>,
    ) -> crate::Result<()> {
        if cams.len() <= 1 {
            // A single frame needs no workers.
            return render_many(&self.renderer, &self.scene, cams, out);
        }
        self.pool(num_threads)?
            .install(|| render_many(&self.renderer, &self.scene, cams, out))
    }

    fn pool(&self, num_threads: usize) -> crate::Result<Arc<rayon::ThreadPool>> {
        let mut pools = self.pools.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, p)) = pools.iter().find(|(n, _)| *n == num_threads) {
            return Ok(p.clone());
        }
        let p = Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(num_threads)
                .build()
                .map_err(|e| SimError::Internal(format!("thread pool: {e}")))?,
        );
        pools.push((num_threads, p.clone()));
        Ok(p)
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
            pools: Mutex::new(Vec::new()),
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
    /// With `out` (a dict of C-contiguous arrays `rgb` uint8 [N, H, W, 3], `depth` float32
    /// [N, H, W], `semantic` and `material` uint8 [N, H, W], e.g. from an earlier call), frames
    /// are written into those arrays and `out` is returned.
    #[pyo3(signature = (x, y, heading, num_threads=0, out=None))]
    fn render_many<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray1<'py, f64>,
        y: PyReadonlyArray1<'py, f64>,
        heading: PyReadonlyArray1<'py, f64>,
        num_threads: usize,
        out: Option<Bound<'py, PyDict>>,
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
        let px = self.renderer.config().width * self.renderer.config().height;
        // rgb (3) + depth (4) + semantic (1) + material (1) bytes per pixel.
        let bytes = x.len().saturating_mul(px).saturating_mul(9);
        if bytes > super::MAX_OUTPUT_BYTES {
            return Err(SimError::vision(
                "poses",
                format!(
                    "{} poses of {px} pixels need {:.1} GiB; expected at most {} GiB per call \
                     (render in chunks)",
                    x.len(),
                    bytes as f64 / f64::from(1u32 << 30),
                    super::MAX_OUTPUT_BYTES >> 30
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
        let Some(out) = out else {
            let b = super::run_long(py, || self.render_batch(&cams, num_threads))?;
            return self.to_dict(py, b, Some(n));
        };
        let (h, w) = (self.renderer.config().height, self.renderer.config().width);
        let mut rgb = out_array::<u8>(&out, "rgb", &[n, h, w, 3])?;
        let mut depth = out_array::<f32>(&out, "depth", &[n, h, w])?;
        let mut semantic = out_array::<u8>(&out, "semantic", &[n, h, w])?;
        let mut material = out_array::<u8>(&out, "material", &[n, h, w])?;
        let mut frame = FrameMut {
            rgb: rgb.as_slice_mut()?,
            depth: depth.as_slice_mut()?,
            semantic: semantic.as_slice_mut()?,
            material: material.as_slice_mut()?,
        };
        super::run_long(py, || self.render_into(&cams, num_threads, &mut frame))?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let c = self.renderer.config();
        format!(
            "Renderer(scene={:?}, {}x{}, hfov_deg={}, camera_height={})",
            self.entry.scene.id, c.width, c.height, c.hfov_deg, c.camera_height
        )
    }
}

/// `out[key]` as a writable C-contiguous array of element type `T` and shape `shape`.
fn out_array<'py, T: numpy::Element>(
    out: &Bound<'py, PyDict>,
    key: &str,
    shape: &[usize],
) -> PyResult<numpy::PyReadwriteArrayDyn<'py, T>> {
    let want = || {
        format!(
            "expected out[{key:?}] a C-contiguous {} array of shape {shape:?}",
            std::any::type_name::<T>()
        )
    };
    let item = out
        .get_item(key)?
        .ok_or_else(|| to_py(SimError::vision("out", want())))?;
    let arr = item
        .cast_into::<numpy::PyArrayDyn<T>>()
        .map_err(|_| to_py(SimError::vision("out", want())))?;
    if arr.shape() != shape || !arr.is_c_contiguous() {
        return Err(to_py(SimError::vision(
            "out",
            format!("{}, got shape {:?}", want(), arr.shape()),
        )));
    }
    arr.try_readwrite().map_err(|_| {
        to_py(SimError::vision(
            "out",
            format!("{key}: array is already borrowed"),
        ))
    })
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
