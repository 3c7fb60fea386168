//! Rendering over prepared scenes: [`SceneViews`] (one renderer, every scene of a batch prepared
//! once) and [`render_many`] (many frames of one scene in parallel on the current rayon pool).

use std::sync::Arc;

use rayon::prelude::*;

use crate::error::{Result, SimError};
use crate::resources::SceneEntry;

use super::{Camera, Frame, FrameMut, RenderScratch, Renderer, VisionConfig, VisionScene};

/// The renderer and the prepared scenes of one owner (a batch's sensor group).
pub struct SceneViews {
    renderer: Renderer,
    scenes: Vec<VisionScene>,
}

impl SceneViews {
    /// Checks the config against every scene and prepares them.
    pub fn new(cfg: &VisionConfig, entries: &[Arc<SceneEntry>]) -> Result<SceneViews> {
        let renderer = Renderer::new(cfg)?;
        for e in entries {
            cfg.check_scene(&e.scene)?;
        }
        Ok(SceneViews {
            renderer,
            scenes: entries.iter().map(|e| VisionScene::new(&e.scene)).collect(),
        })
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }
    pub fn config(&self) -> &VisionConfig {
        self.renderer.config()
    }

    /// A frame of the configured size, to render into.
    pub fn new_frame(&self) -> Frame {
        Frame::new(self.config().width, self.config().height)
    }

    /// Renders scene `scene` from plan position `position` facing `heading` (radians) at the
    /// configured camera height into `frame`.
    pub fn render(
        &self,
        scene: usize,
        position: [f64; 2],
        heading: f64,
        scratch: &mut RenderScratch,
        frame: &mut Frame,
    ) -> Result<()> {
        let vs = self.scenes.get(scene).ok_or_else(|| {
            SimError::argument(
                "scene",
                format!(
                    "expected a scene index < {}, got {scene}",
                    self.scenes.len()
                ),
            )
        })?;
        let cfg = self.renderer.config();
        if frame.width != cfg.width || frame.height != cfg.height {
            *frame = self.new_frame();
        }
        let cam = Camera {
            position,
            z: cfg.camera_height,
            heading,
        };
        self.renderer
            .render(vs, &cam, scratch, &mut frame.view_mut())
    }
}

/// Renders frame k of `cams` into the k-th frame-sized chunk of each buffer of `out`, in
/// parallel on the current rayon pool (each worker with its own scratch).
pub fn render_many(
    renderer: &Renderer,
    scene: &VisionScene,
    cams: &[Camera],
    out: &mut FrameMut<'_>,
) -> Result<()> {
    let px = renderer.config().width * renderer.config().height;
    let n = cams.len();
    if out.rgb.len() != 3 * px * n
        || out.depth.len() != px * n
        || out.semantic.len() != px * n
        || out.material.len() != px * n
    {
        return Err(SimError::Internal("render_many: buffer sizes".into()));
    }
    out.rgb
        .par_chunks_mut(3 * px)
        .zip(out.depth.par_chunks_mut(px))
        .zip(out.semantic.par_chunks_mut(px))
        .zip(out.material.par_chunks_mut(px))
        .zip(cams.par_iter())
        .try_for_each_init(
            RenderScratch::default,
            |scratch, ((((rgb, depth), semantic), material), cam)| {
                crate::util::check_interrupt()?;
                let mut frame = FrameMut {
                    rgb,
                    depth,
                    semantic,
                    material,
                };
                renderer.render(scene, cam, scratch, &mut frame)
            },
        )
}
