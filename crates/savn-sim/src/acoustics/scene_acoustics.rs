//! The acoustic view of one scene that ray traces read: geometry, wall visibility, receiver
//! points and the tracer's cells. Kept apart from the engine's rendering and mixing because a
//! bake's key hashes the source text traces depend on ([`super::bake`]): edits to the per-pose
//! rendering in `engine.rs` must not invalidate every bake.

use std::sync::{Arc, OnceLock};

use super::ism::wall_visibility;
use super::paths::{Geometry, P3};
use super::raytrace::{trace_in, Cells, Histograms, ReceiverMap, TraceParams};
use crate::error::Result;
use crate::scene::Scene;

/// Acoustic view of one scene.
#[derive(Debug)]
pub struct SceneAcoustics {
    pub geom: Geometry,
    pub vis: Vec<bool>,
    /// Receiver points: nav nodes at ear height (index = node id).
    pub receivers: Vec<P3>,
    /// The ray tracer's room cells and the receivers' map over them, built by the first trace
    /// (they depend on the scene, the receivers and the receiver radius only).
    grid: OnceLock<(Cells, Arc<ReceiverMap>)>,
}

impl SceneAcoustics {
    pub fn new(scene: &Scene, receivers: Vec<P3>) -> SceneAcoustics {
        let geom = Geometry::new(scene);
        let vis = wall_visibility(&geom);
        SceneAcoustics {
            geom,
            vis,
            receivers,
            grid: OnceLock::new(),
        }
    }

    /// The cells for `radius` and the receivers' map over them (kept for the first radius
    /// asked for; another one is built on each call).
    fn grid(&self, radius: f64) -> std::borrow::Cow<'_, (Cells, Arc<ReceiverMap>)> {
        let build = || {
            let cells = Cells::new(&self.geom, radius);
            let map = Arc::new(ReceiverMap::new(&cells, &self.receivers));
            (cells, map)
        };
        let g = self.grid.get_or_init(build);
        if g.0.radius() == radius {
            std::borrow::Cow::Borrowed(g)
        } else {
            std::borrow::Cow::Owned(build())
        }
    }

    /// Which histogram rows the receivers read, for cells of `radius`.
    pub fn receiver_map(&self, radius: f64) -> Arc<ReceiverMap> {
        self.grid(radius).1.clone()
    }

    /// The ray-traced late-energy histograms of `source` at every receiver;
    /// `Err(Interrupted)` on Ctrl-C (nothing partial is returned).
    pub fn trace(&self, source: P3, p: &TraceParams) -> Result<Histograms> {
        let g = self.grid(p.radius);
        trace_in(&self.geom, &g.0, &g.1, source, p)
    }
}

/// Receiver points for a scene's navigation graph: every node at ear height (index = node id).
pub fn ear_receivers(graph: &crate::nav::NavGraph, ear_height: f64) -> Vec<P3> {
    graph
        .positions()
        .iter()
        .map(|p| [p[0], p[1], ear_height])
        .collect()
}
