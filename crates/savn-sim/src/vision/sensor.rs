//! The `rgb`, `depth` and `semantic` sensors.
//!
//! The three sensors of one batch share one [`VisionShared`] (the renderer and every scene
//! prepared once at build time) and one render per env and step: the first of them to observe
//! an env renders the full frame into a per-thread cache keyed by (shared instance, scene,
//! pose); the others copy from it when the key matches. A frame is a pure function of its key,
//! so hits and misses cannot change an observation, whatever the thread count.

use std::any::Any;
use std::cell::RefCell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};

use crate::error::{Result, SimError};
use crate::sensors::{DType, Resources, SceneEntry, Sensor, SensorContext, SensorOut, SensorSpec};

use super::{Camera, Frame, RenderScratch, Renderer, VisionConfig, VisionScene, SEMANTIC_CLASSES};

/// The renderer and the prepared scenes of one batch.
pub struct VisionShared {
    uid: u64,
    renderer: Renderer,
    entries: Vec<Arc<SceneEntry>>,
    scenes: Vec<VisionScene>,
}

static NEXT_UID: AtomicU64 = AtomicU64::new(1);
static REGISTRY: Mutex<Vec<Weak<VisionShared>>> = Mutex::new(Vec::new());

impl VisionShared {
    /// Checks the config against every scene and prepares them.
    pub fn new(cfg: &VisionConfig, entries: &[Arc<SceneEntry>]) -> Result<VisionShared> {
        let renderer = Renderer::new(cfg)?;
        for e in entries {
            cfg.check_scene(&e.scene)?;
        }
        Ok(VisionShared {
            uid: NEXT_UID.fetch_add(1, Ordering::Relaxed),
            renderer,
            entries: entries.to_vec(),
            scenes: entries.iter().map(|e| VisionScene::new(&e.scene)).collect(),
        })
    }

    /// The instance shared by every vision sensor built for the same scenes and config
    /// (built on first use; it holds its scenes alive, so identity by pointer is sound).
    pub fn shared(cfg: &VisionConfig, res: &Resources) -> Result<Arc<VisionShared>> {
        let mut reg = REGISTRY.lock().unwrap_or_else(|e| e.into_inner());
        reg.retain(|w| w.strong_count() > 0);
        for w in reg.iter() {
            if let Some(v) = w.upgrade() {
                let same = v.renderer.config() == cfg
                    && v.entries.len() == res.scenes.len()
                    && v.entries
                        .iter()
                        .zip(&res.scenes)
                        .all(|(a, b)| Arc::ptr_eq(a, b));
                if same {
                    return Ok(v);
                }
            }
        }
        let v = Arc::new(VisionShared::new(cfg, &res.scenes)?);
        reg.push(Arc::downgrade(&v));
        Ok(v)
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// Runs `f` on the frame of `ctx`'s pose, rendering it unless this thread just did.
    fn with_frame<R>(&self, ctx: &SensorContext<'_>, f: impl FnOnce(&Frame) -> R) -> Result<R> {
        let scene = self.scenes.get(ctx.scene_index).ok_or_else(|| {
            SimError::Internal(format!(
                "vision sensor: scene index {} out of {} scenes",
                ctx.scene_index,
                self.scenes.len()
            ))
        })?;
        let p = ctx.position();
        let heading = ctx.heading_rad();
        let key = FrameKey {
            uid: self.uid,
            scene: ctx.scene_index,
            pose: [p[0].to_bits(), p[1].to_bits(), heading.to_bits()],
        };
        CACHE.with(|cell| {
            let mut cache = cell.borrow_mut();
            let cache = &mut *cache;
            if cache.key != Some(key) {
                cache.key = None;
                let cfg = self.renderer.config();
                if cache.frame.width != cfg.width || cache.frame.height != cfg.height {
                    cache.frame = Frame::new(cfg.width, cfg.height);
                }
                let cam = Camera {
                    position: p,
                    z: cfg.camera_height,
                    heading,
                };
                self.renderer.render(
                    scene,
                    &cam,
                    &mut cache.scratch,
                    &mut cache.frame.view_mut(),
                )?;
                cache.key = Some(key);
            }
            Ok(f(&cache.frame))
        })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct FrameKey {
    uid: u64,
    scene: usize,
    pose: [u64; 3],
}

#[derive(Default)]
struct FrameCache {
    key: Option<FrameKey>,
    frame: Frame,
    scratch: RenderScratch,
}

thread_local! {
    static CACHE: RefCell<FrameCache> = RefCell::new(FrameCache::default());
}

/// Which image a [`VisionSensor`] returns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VisionKind {
    /// uint8 [H, W, 3].
    Rgb,
    /// float32 [H, W, 1], planar metres clipped to [min, max] (normalised to [0, 1] if set).
    Depth,
    /// uint8 [H, W], ids of [`SEMANTIC_CLASSES`].
    Semantic,
}

/// The `rgb`, `depth` or `semantic` sensor.
pub struct VisionSensor {
    spec: SensorSpec,
    kind: VisionKind,
    shared: Arc<VisionShared>,
}

impl VisionSensor {
    pub fn new(kind: VisionKind, cfg: &VisionConfig, res: &Resources) -> Result<VisionSensor> {
        let shared = VisionShared::shared(cfg, res)?;
        let (h, w) = (cfg.height, cfg.width);
        let spec = match kind {
            VisionKind::Rgb => SensorSpec {
                name: "rgb".into(),
                shape: vec![h, w, 3],
                dtype: DType::U8,
                low: 0.0,
                high: 255.0,
            },
            VisionKind::Depth => SensorSpec {
                name: "depth".into(),
                shape: vec![h, w, 1],
                dtype: DType::F32,
                low: if cfg.normalize_depth {
                    0.0
                } else {
                    cfg.min_depth as f32
                },
                high: if cfg.normalize_depth {
                    1.0
                } else {
                    cfg.max_depth as f32
                },
            },
            VisionKind::Semantic => SensorSpec {
                name: "semantic".into(),
                shape: vec![h, w],
                dtype: DType::U8,
                low: 0.0,
                high: (SEMANTIC_CLASSES.len() - 1) as f32,
            },
        };
        Ok(VisionSensor { spec, kind, shared })
    }
}

impl Sensor for VisionSensor {
    fn spec(&self) -> &SensorSpec {
        &self.spec
    }

    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        _scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()> {
        let cfg = self.shared.renderer.config();
        let n = self.spec.len();
        self.shared.with_frame(ctx, |fr| match (self.kind, out) {
            (VisionKind::Rgb, SensorOut::U8(o)) if o.len() == n => {
                o.copy_from_slice(&fr.rgb);
                Ok(())
            }
            (VisionKind::Semantic, SensorOut::U8(o)) if o.len() == n => {
                o.copy_from_slice(&fr.semantic);
                Ok(())
            }
            (VisionKind::Depth, SensorOut::F32(o)) if o.len() == n => {
                for (o, &d) in o.iter_mut().zip(&fr.depth) {
                    *o = cfg.map_depth(d);
                }
                Ok(())
            }
            _ => Err(SimError::Internal(format!(
                "sensor `{}` got a buffer of the wrong type or length",
                self.spec.name
            ))),
        })?
    }
}

/// Builds the vision sensor called `name` (`rgb`, `depth` or `semantic`).
pub fn build(name: &str, cfg: &VisionConfig, res: &Resources) -> Result<Box<dyn Sensor>> {
    let kind = match name {
        "rgb" => VisionKind::Rgb,
        "depth" => VisionKind::Depth,
        "semantic" => VisionKind::Semantic,
        other => {
            return Err(SimError::config(
                "sensors",
                format!("`{other}` is not a vision sensor; expected rgb, depth or semantic"),
            ))
        }
    };
    Ok(Box::new(VisionSensor::new(kind, cfg, res)?))
}
