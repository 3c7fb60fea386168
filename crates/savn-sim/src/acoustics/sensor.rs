//! The audio sensors of the batch env: `audio` (the binaural mixture's spectrogram, [2, 65, 26]
//! float32), `audio_target` (the clean target-only spectrogram, same shape) and `waveform` (the
//! binaural mixture itself, [2, 16000] float32). All three share one [`Engine`] (and its cache)
//! per batch; each env owns its DSP scratch.

use std::any::Any;
use std::sync::Arc;

use crate::dsp::{DspScratch, SPEC_F, SPEC_LEN, SPEC_T, WAVE_LEN};
use crate::error::{Result, SimError};
use crate::sensors::{DType, Resources, Sensor, SensorContext, SensorOut, SensorSpec};

use super::engine::{Engine, Mixture};
use super::AudioConfig;

/// What an audio sensor outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AudioOutput {
    Spectrogram(Mixture),
    Waveform,
}

/// Builds the audio sensor called `name` (`audio`, `audio_target` or `waveform`).
pub fn build(name: &str, cfg: &AudioConfig, res: &Resources) -> Result<Box<dyn Sensor>> {
    let output = match name {
        "audio" => AudioOutput::Spectrogram(Mixture::All),
        "audio_target" => AudioOutput::Spectrogram(Mixture::Target),
        "waveform" => AudioOutput::Waveform,
        other => {
            return Err(SimError::config(
                "sensors",
                format!("`{other}` is not an audio sensor"),
            ))
        }
    };
    Ok(Box::new(AudioSensor::new(name, cfg, res, output)?))
}

/// One audio sensor over the shared engine.
pub struct AudioSensor {
    spec: SensorSpec,
    engine: Arc<Engine>,
    output: AudioOutput,
}

struct Scratch {
    dsp: DspScratch,
    wave: Vec<f32>,
}

impl AudioSensor {
    pub fn new(
        name: &str,
        cfg: &AudioConfig,
        res: &Resources,
        output: AudioOutput,
    ) -> Result<Self> {
        if res.bank.num_clips() == 0 {
            return Err(SimError::audio(
                "clips",
                format!("sensor `{name}` needs a sound bank with at least one clip"),
            ));
        }
        let engine = Engine::shared(cfg, res)?;
        let (shape, low, high) = match output {
            AudioOutput::Spectrogram(_) => (vec![2, SPEC_F, SPEC_T], 0.0, f32::MAX),
            AudioOutput::Waveform => (vec![2, WAVE_LEN], f32::MIN, f32::MAX),
        };
        Ok(AudioSensor {
            spec: SensorSpec {
                name: name.to_string(),
                shape,
                dtype: DType::F32,
                low,
                high,
            },
            engine,
            output,
        })
    }

    pub fn engine(&self) -> &Arc<Engine> {
        &self.engine
    }
}

impl Sensor for AudioSensor {
    fn spec(&self) -> &SensorSpec {
        &self.spec
    }

    fn new_scratch(&self) -> Box<dyn Any + Send> {
        Box::new(Scratch {
            dsp: self.engine.plans.scratch(),
            wave: vec![0.0; 2 * WAVE_LEN],
        })
    }

    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()> {
        let SensorOut::F32(o) = out else {
            return Err(SimError::Internal(
                "audio sensors expect an f32 buffer".into(),
            ));
        };
        let Some(s) = scratch.downcast_mut::<Scratch>() else {
            return Err(SimError::Internal(
                "audio sensor scratch of another sensor".into(),
            ));
        };
        let mixture = match self.output {
            AudioOutput::Spectrogram(m) => m,
            AudioOutput::Waveform => Mixture::All,
        };
        let wave: &mut [f32] = match self.output {
            AudioOutput::Waveform => o,
            AudioOutput::Spectrogram(_) => &mut s.wave,
        };
        self.engine.step_waveform(
            ctx.scene_index,
            ctx.scene,
            &ctx.episode.sources,
            ctx.episode.target as usize,
            ctx.pose.node,
            ctx.pose.heading,
            mixture,
            &mut s.dsp,
            wave,
        )?;
        if let AudioOutput::Spectrogram(_) = self.output {
            for ear in 0..2 {
                self.engine.plans.spectrogram(
                    &s.wave[ear * WAVE_LEN..(ear + 1) * WAVE_LEN],
                    &mut o[ear * SPEC_LEN..(ear + 1) * SPEC_LEN],
                    &mut s.dsp,
                )?;
            }
        }
        Ok(())
    }
}
