//! PyO3 bindings (feature `python`, enabled by maturin). Thin: convert arguments, call one core
//! function with the GIL released, convert the result; every error goes through [`to_py`].
//! Feature areas live in submodules, each with a `register` function; `python/savn/_sim.pyi`
//! types the module.

mod acoustics;
mod batch;
mod vision;

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use pyo3::create_exception;
use pyo3::exceptions::{
    PyFileNotFoundError, PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::acoustics::engine::PointAcoustics;
use crate::nav::{NavConfig, NavGraph};
use crate::resources::SceneEntry;
use crate::scene::generate::{generate, LayoutKind};
use crate::scene::Scene;
use crate::SimError;

// Created under the `savn` module (re-exported by `savn/__init__.py`), so they print as
// `savn.ConfigError` and pickle by that name (torchrun workers, multiprocessing).
create_exception!(
    savn,
    SavnError,
    PyValueError,
    "Base class of savn's input errors."
);
create_exception!(
    savn,
    SceneError,
    SavnError,
    "A scene file or value is malformed."
);
create_exception!(
    savn,
    InfeasibleError,
    SavnError,
    "A scene cannot host what was asked."
);
create_exception!(
    savn,
    ConfigError,
    SavnError,
    "A configuration value is unknown or out of range."
);
create_exception!(
    savn,
    DatasetError,
    SavnError,
    "An episode dataset is malformed or truncated."
);
create_exception!(savn, ActionError, SavnError, "An action array is invalid.");
create_exception!(savn, AudioError, SavnError, "Audio input is invalid.");
create_exception!(savn, VisionError, SavnError, "A vision request is invalid.");
create_exception!(
    savn,
    InternalError,
    PyRuntimeError,
    "An internal invariant of savn failed: a bug in savn, not in the input (please report it)."
);

/// Largest output one call may allocate (`render_many` frames, `AudioRenderer.render` rows):
/// beyond it the call is an error naming the pose count, not an out-of-memory kill.
pub(crate) const MAX_OUTPUT_BYTES: usize = 4 << 30;

/// The one mapping from core errors to Python exceptions.
pub(crate) fn to_py(e: SimError) -> PyErr {
    let msg = e.to_string();
    match e {
        SimError::Scene { .. } => SceneError::new_err(msg),
        SimError::Infeasible { .. } => InfeasibleError::new_err(msg),
        SimError::Config { .. } => ConfigError::new_err(msg),
        SimError::Dataset { .. } => DatasetError::new_err(msg),
        SimError::Action { .. } => ActionError::new_err(msg),
        SimError::Audio { .. } => AudioError::new_err(msg),
        SimError::Vision { .. } => VisionError::new_err(msg),
        SimError::Argument { .. } => SavnError::new_err(msg),
        SimError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        SimError::Io { .. } => PyOSError::new_err(msg),
        SimError::Internal(_) => InternalError::new_err(msg),
        SimError::Interrupted => PyKeyboardInterrupt::new_err(msg),
    }
}

/// Runs long core work on a helper thread with the GIL released while this thread polls for
/// signals every 50 ms, so Ctrl-C interrupts it: the core stops at its next
/// `check_interrupt` and the signal handler's exception (KeyboardInterrupt) propagates. A
/// panic in the work becomes `InternalError`, never a `PanicException`.
pub(crate) fn run_long<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> crate::Result<T> + Send,
) -> PyResult<T> {
    use std::sync::{Condvar, Mutex};
    use std::time::Duration;
    let slot: (Mutex<Option<crate::Result<T>>>, Condvar) = (Mutex::new(None), Condvar::new());
    let wait = |timeout: Option<Duration>| -> Option<crate::Result<T>> {
        let (m, cv) = &slot;
        let mut g = m.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(r) = g.take() {
                return Some(r);
            }
            match timeout {
                Some(t) => {
                    let (ng, res) = cv.wait_timeout(g, t).unwrap_or_else(|e| e.into_inner());
                    g = ng;
                    if res.timed_out() {
                        return g.take();
                    }
                }
                None => g = cv.wait(g).unwrap_or_else(|e| e.into_inner()),
            }
        }
    };
    std::thread::scope(|s| {
        s.spawn(|| {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|p| {
                let what = p
                    .downcast_ref::<&str>()
                    .map(|m| m.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                Err(SimError::Internal(format!("panic in the core: {what}")))
            });
            let (m, cv) = &slot;
            *m.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            cv.notify_all();
        });
        loop {
            if let Some(r) = py.detach(|| wait(Some(Duration::from_millis(50)))) {
                return r.py_err();
            }
            if let Err(e) = py.check_signals() {
                crate::util::request_interrupt(true);
                let _ = py.detach(|| wait(None));
                crate::util::request_interrupt(false);
                return Err(e);
            }
        }
    })
}

/// Shorthand: core result -> Python result.
pub(crate) trait IntoPy<T> {
    fn py_err(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for crate::Result<T> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// A value as JSON text; a failure is an internal error (the core's types always serialise).
pub(crate) fn json<T: serde::Serialize>(v: &T) -> PyResult<String> {
    serde_json::to_string(v)
        .map_err(|e| SimError::Internal(format!("JSON: {e}")))
        .py_err()
}

/// A scene with its navigability graph (immutable, shared with the core without copies).
#[pyclass(name = "Scene", module = "savn._sim", frozen)]
pub struct PyScene {
    pub(crate) inner: Arc<SceneEntry>,
    /// What the point queries of `savn.acoustics` (`rir`, `mix`) reuse, built by the first.
    points: OnceLock<PointAcoustics>,
}

impl PyScene {
    pub(crate) fn new(inner: Arc<SceneEntry>) -> PyScene {
        PyScene {
            inner,
            points: OnceLock::new(),
        }
    }

    pub(crate) fn from_scene(scene: Scene, nav: &NavConfig) -> crate::Result<PyScene> {
        let graph = NavGraph::build(&scene, nav)?;
        Ok(PyScene::new(Arc::new(SceneEntry { scene, graph })))
    }

    /// The scene's point-query state (built on first use: call with the GIL released).
    pub(crate) fn points(&self) -> &PointAcoustics {
        self.points
            .get_or_init(|| PointAcoustics::new(&self.inner.scene))
    }
}

fn nav_config(grid_size: f64, agent_radius: f64) -> crate::Result<NavConfig> {
    let nav = NavConfig {
        grid_size,
        agent_radius,
        ..NavConfig::default()
    };
    nav.check()?;
    Ok(nav)
}

#[pymethods]
impl PyScene {
    /// Scene id.
    #[getter]
    fn id(&self) -> String {
        self.inner.scene.id.clone()
    }
    /// Layout kind (apartment, office, hotel, room, shoebox, custom...).
    #[getter]
    fn kind(&self) -> String {
        self.inner.scene.kind.clone()
    }
    #[getter]
    fn ceiling_height(&self) -> f64 {
        self.inner.scene.ceiling_height
    }
    /// Walkable floor area of the rooms in square metres.
    #[getter]
    fn floor_area(&self) -> f64 {
        self.inner.scene.floor_area()
    }
    /// ((xmin, ymin), (xmax, ymax)) of the plan.
    fn bounds(&self) -> ((f64, f64), (f64, f64)) {
        let (a, b) = self.inner.scene.bounds();
        ((a[0], a[1]), (b[0], b[1]))
    }
    /// The scene as JSON text (the documented scene format).
    fn to_json(&self) -> String {
        self.inner.scene.to_json()
    }
    /// Writes the scene as JSON (atomically).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.inner.scene.save(&path).py_err()
    }
    /// The navigability graph: dict with `positions` [n, 2] float64 (metres), `edges` [m, 2]
    /// int64 (undirected, i < j), `grid_size`.
    fn graph<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        use numpy::{PyArray1, PyArrayMethods};
        let g = &self.inner.graph;
        let pos: Vec<f64> = g.positions().iter().flat_map(|p| [p[0], p[1]]).collect();
        let edges: Vec<i64> = g
            .edges()
            .iter()
            .flat_map(|&(a, b)| [a as i64, b as i64])
            .collect();
        let d = PyDict::new(py);
        d.set_item(
            "positions",
            PyArray1::from_vec(py, pos).reshape([g.num_nodes(), 2])?,
        )?;
        let m = edges.len() / 2;
        d.set_item("edges", PyArray1::from_vec(py, edges).reshape([m, 2])?)?;
        d.set_item("grid_size", g.grid_size())?;
        Ok(d)
    }
    /// Geodesic distance in metres from every node to `goal` (inf where unreachable).
    fn geodesic_from<'py>(
        &self,
        py: Python<'py>,
        goal: u32,
    ) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
        self.inner.graph.check_node(goal, "goal").py_err()?;
        let d = py.detach(|| self.inner.graph.geodesic_from(goal));
        Ok(numpy::PyArray1::from_vec(py, d))
    }
    /// Node ids of one shortest path from `start` to `goal` (inclusive); None if unreachable.
    fn shortest_path(&self, start: u32, goal: u32) -> PyResult<Option<Vec<u32>>> {
        self.inner.graph.check_node(start, "start").py_err()?;
        self.inner.graph.check_node(goal, "goal").py_err()?;
        Ok(self.inner.graph.shortest_path(start, goal))
    }
    /// Minimum number of actions (turns cost one, Stop included) from a pose to `goal`.
    fn optimal_actions(&self, node: u32, heading: u8, goal: u32) -> PyResult<Option<u32>> {
        self.inner.graph.check_node(node, "node").py_err()?;
        self.inner.graph.check_node(goal, "goal").py_err()?;
        if heading > 3 {
            return Err(SimError::argument(
                "heading",
                format!("expected 0..=3, got {heading}"),
            ))
            .py_err();
        }
        Ok(self
            .inner
            .graph
            .optimal_actions(crate::nav::Pose { node, heading }, goal))
    }
    /// Number of graph nodes.
    #[getter]
    fn num_nodes(&self) -> usize {
        self.inner.graph.num_nodes()
    }
    /// Node nearest to (x, y); a NaN or infinite coordinate is an error naming it.
    fn nearest_node(&self, x: f64, y: f64) -> PyResult<u32> {
        for (name, v) in [("x", x), ("y", y)] {
            if !v.is_finite() {
                return Err(SimError::argument(
                    name,
                    format!("expected a finite coordinate in metres, got {v}"),
                ))
                .py_err();
            }
        }
        Ok(self.inner.graph.nearest_node([x, y]))
    }
    fn __repr__(&self) -> String {
        format!(
            "Scene(id={:?}, kind={:?}, floor_area={:.1} m2, nodes={})",
            self.inner.scene.id,
            self.inner.scene.kind,
            self.inner.scene.floor_area(),
            self.inner.graph.num_nodes()
        )
    }
}

#[pyfunction]
#[pyo3(signature = (width, depth, height, absorption=0.2, scattering=0.0, grid_size=0.5, agent_radius=0.15))]
#[allow(clippy::too_many_arguments)]
fn scene_shoebox(
    py: Python<'_>,
    width: f64,
    depth: f64,
    height: f64,
    absorption: f64,
    scattering: f64,
    grid_size: f64,
    agent_radius: f64,
) -> PyResult<PyScene> {
    let nav = nav_config(grid_size, agent_radius).py_err()?;
    let s = Scene::shoebox(width, depth, height, absorption, scattering).py_err()?;
    run_long(py, || PyScene::from_scene(s, &nav))
}

#[pyfunction]
#[pyo3(signature = (kind, seed, id=None, grid_size=0.5, agent_radius=0.15))]
fn scene_generate(
    py: Python<'_>,
    kind: &str,
    seed: u64,
    id: Option<String>,
    grid_size: f64,
    agent_radius: f64,
) -> PyResult<PyScene> {
    let k = LayoutKind::parse(kind)
        .ok_or_else(|| {
            SimError::argument(
                "kind",
                format!("expected one of apartment, office, hotel, room, got {kind:?}"),
            )
        })
        .py_err()?;
    let nav = nav_config(grid_size, agent_radius).py_err()?;
    let id = id.unwrap_or_else(|| format!("{kind}-{seed}"));
    run_long(py, || PyScene::from_scene(generate(k, seed, &id)?, &nav))
}

#[pyfunction]
#[pyo3(signature = (path, grid_size=0.5, agent_radius=0.15))]
fn scene_load(
    py: Python<'_>,
    path: PathBuf,
    grid_size: f64,
    agent_radius: f64,
) -> PyResult<PyScene> {
    let nav = nav_config(grid_size, agent_radius).py_err()?;
    run_long(py, || PyScene::from_scene(Scene::load(&path)?, &nav))
}

#[pyfunction]
#[pyo3(signature = (text, grid_size=0.5, agent_radius=0.15))]
fn scene_from_json(
    py: Python<'_>,
    text: &str,
    grid_size: f64,
    agent_radius: f64,
) -> PyResult<PyScene> {
    let nav = nav_config(grid_size, agent_radius).py_err()?;
    run_long(py, || {
        PyScene::from_scene(Scene::from_json(text, "<string>")?, &nav)
    })
}

#[pymodule]
fn _sim(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("SavnError", py.get_type::<SavnError>())?;
    m.add("SceneError", py.get_type::<SceneError>())?;
    m.add("InfeasibleError", py.get_type::<InfeasibleError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    m.add("ActionError", py.get_type::<ActionError>())?;
    m.add("AudioError", py.get_type::<AudioError>())?;
    m.add("VisionError", py.get_type::<VisionError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    m.add_class::<PyScene>()?;
    m.add_function(wrap_pyfunction!(scene_shoebox, m)?)?;
    m.add_function(wrap_pyfunction!(scene_generate, m)?)?;
    m.add_function(wrap_pyfunction!(scene_load, m)?)?;
    m.add_function(wrap_pyfunction!(scene_from_json, m)?)?;
    batch::register(m)?;
    vision::register(m)?;
    acoustics::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
