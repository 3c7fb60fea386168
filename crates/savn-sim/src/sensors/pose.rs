//! The `pose` sensor: [x, y, heading_rad, step] as float32 (a debugging / privileged sensor).

use std::any::Any;

use crate::error::{Result, SimError};
use crate::vision::Frame;

use super::{DType, Sensor, SensorContext, SensorOut, SensorSpec};

pub struct PoseSensor {
    spec: SensorSpec,
}

impl PoseSensor {
    pub fn new() -> Self {
        PoseSensor {
            spec: SensorSpec {
                name: "pose".into(),
                shape: vec![4],
                dtype: DType::F32,
                low: -1e6,
                high: 1e6,
            },
        }
    }
}

impl Default for PoseSensor {
    fn default() -> Self {
        Self::new()
    }
}

impl Sensor for PoseSensor {
    fn spec(&self) -> &SensorSpec {
        &self.spec
    }
    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        _frame: Option<&Frame>,
        _scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()> {
        let SensorOut::F32(o) = out else {
            return Err(SimError::Internal(
                "pose sensor expects an f32 buffer".into(),
            ));
        };
        let p = ctx.position();
        o.copy_from_slice(&[
            p[0] as f32,
            p[1] as f32,
            ctx.heading_rad() as f32,
            ctx.step as f32,
        ]);
        Ok(())
    }
}
