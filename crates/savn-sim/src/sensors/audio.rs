//! The audio sensors: `audio` (the binaural mixture's spectrogram, [2, 65, 26] float32),
//! `audio_target` (the clean target-only spectrogram, same shape) and `waveform` (the binaural
//! mixture itself, [2, 16000] float32), all rendering through their group's one [`Engine`].

use std::any::Any;
use std::sync::Arc;

use crate::acoustics::{AudioOutput, Engine, Listener};
use crate::dsp::{SPEC_F, SPEC_T, WAVE_LEN};
use crate::error::{Result, SimError};
use crate::vision::Frame;

use super::{DType, Sensor, SensorContext, SensorOut, SensorSpec};

/// One audio sensor over the engine its group hands it.
pub struct AudioSensor {
    spec: SensorSpec,
    engine: Arc<Engine>,
    output: AudioOutput,
}

impl AudioSensor {
    pub fn new(name: &str, output: AudioOutput, engine: Arc<Engine>) -> AudioSensor {
        let (shape, low, high) = match output {
            AudioOutput::Spectrogram(_) => (vec![2, SPEC_F, SPEC_T], 0.0, f32::MAX),
            AudioOutput::Waveform => (vec![2, WAVE_LEN], f32::MIN, f32::MAX),
        };
        AudioSensor {
            spec: SensorSpec {
                name: name.to_string(),
                shape,
                dtype: DType::F32,
                low,
                high,
            },
            engine,
            output,
        }
    }
}

impl Sensor for AudioSensor {
    fn spec(&self) -> &SensorSpec {
        &self.spec
    }

    fn new_scratch(&self) -> Box<dyn Any + Send> {
        Box::new(self.engine.scratch())
    }

    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        _frame: Option<&Frame>,
        scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()> {
        let SensorOut::F32(o) = out else {
            return Err(SimError::Internal(
                "audio sensors expect an f32 buffer".into(),
            ));
        };
        let Some(s) = scratch.downcast_mut() else {
            return Err(SimError::Internal(
                "audio sensor scratch of another sensor".into(),
            ));
        };
        let listener = Listener {
            scene: ctx.scene_index,
            sources: &ctx.episode.sources,
            target: ctx.episode.target as usize,
            node: ctx.pose.node,
            heading: ctx.pose.heading,
        };
        self.engine.render(&listener, self.output, s, o)
    }
}
