//! The read-only inputs a batch is built over: its scenes (with their navigability graphs) and
//! the sound bank. Every module that reads them depends on this one; it depends on none of
//! them but `scene`, `nav` and `dsp`'s constants, so there is no import circle.

use std::sync::Arc;

use crate::dsp::WAVE_LEN;
use crate::episode::ClipPool;
use crate::error::{Result, SimError};
use crate::nav::NavGraph;
use crate::scene::Scene;

/// A scene of the batch with everything derived from it.
#[derive(Debug)]
pub struct SceneEntry {
    pub scene: Scene,
    pub graph: NavGraph,
}

/// The sound bank: `num_clips` mono clips of 1 s at 16 kHz, one class id per clip. Built only
/// by [`ClipBank::new`] (or [`ClipBank::labels`]), the one place that validates a bank, so a
/// value of this type is always consistent.
#[derive(Clone, Debug, Default)]
pub struct ClipBank {
    /// `[num_clips * WAVE_LEN]` float32 samples; empty for a labels-only bank.
    clips: Vec<f32>,
    class_of_clip: Vec<u32>,
    num_classes: usize,
}

/// The only sample rate of bank clips (the spectrogram recipe's).
pub const BANK_SAMPLE_RATE: u32 = 16000;

impl ClipBank {
    /// A bank of `class_ids.len()` clips: `clips` holds them one after the other
    /// (`[num_clips * clip_len]`), each of `clip_len` samples at `sample_rate`. Checks that
    /// clips are 1 s at 16 kHz and finite and that class ids lie in `0..num_classes`.
    pub fn new(
        clips: Vec<f32>,
        clip_len: usize,
        class_ids: &[i64],
        num_classes: usize,
        sample_rate: u32,
    ) -> Result<ClipBank> {
        let mut bank = ClipBank::labels(class_ids, num_classes)?;
        if sample_rate != BANK_SAMPLE_RATE {
            return Err(SimError::audio(
                "sample_rate",
                format!("expected clips at {BANK_SAMPLE_RATE} Hz, got {sample_rate}"),
            ));
        }
        if clip_len != WAVE_LEN {
            return Err(SimError::audio(
                "clip_len",
                format!("expected clips of {WAVE_LEN} samples (1 s at 16 kHz), got {clip_len}"),
            ));
        }
        let n = class_ids.len();
        if clips.len() != n * clip_len {
            return Err(SimError::audio(
                "clips",
                format!(
                    "expected [{n} clips, {clip_len}] samples, got {} values",
                    clips.len()
                ),
            ));
        }
        if let Some(i) = clips.iter().position(|v| !v.is_finite()) {
            return Err(SimError::audio(
                "clips",
                format!(
                    "expected finite samples, got {} in clip {} at sample {}",
                    clips[i],
                    i / clip_len,
                    i % clip_len
                ),
            ));
        }
        bank.clips = clips;
        Ok(bank)
    }

    /// A bank of labels only (no samples): enough to sample episodes, not to render audio.
    pub fn labels(class_ids: &[i64], num_classes: usize) -> Result<ClipBank> {
        if num_classes == 0 {
            return Err(SimError::audio(
                "num_classes",
                "expected at least one class",
            ));
        }
        let class_of_clip = class_ids
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                u32::try_from(c)
                    .ok()
                    .filter(|&c| (c as usize) < num_classes)
                    .ok_or_else(|| {
                        SimError::audio(
                            "class_ids",
                            format!(
                                "expected class ids in [0, {num_classes}), got {c} for clip {i}"
                            ),
                        )
                    })
            })
            .collect::<Result<Vec<u32>>>()?;
        Ok(ClipBank {
            clips: Vec::new(),
            class_of_clip,
            num_classes,
        })
    }

    pub fn num_clips(&self) -> usize {
        self.class_of_clip.len()
    }
    pub fn num_classes(&self) -> usize {
        self.num_classes
    }
    /// Whether the bank holds samples (audio sensors need them).
    pub fn has_samples(&self) -> bool {
        !self.clips.is_empty()
    }
    /// The class of clip `id`, if there is such a clip.
    pub fn class_of(&self, id: u32) -> Option<u32> {
        self.class_of_clip.get(id as usize).copied()
    }
    pub fn class_of_clip(&self) -> &[u32] {
        &self.class_of_clip
    }
    /// The samples of clip `id` (`WAVE_LEN` of them), if the bank has samples and that clip.
    pub fn clip(&self, id: u32) -> Option<&[f32]> {
        let s = id as usize * WAVE_LEN;
        self.clips.get(s..s + WAVE_LEN)
    }

    /// The pool of clips an episode may draw: per class, the clips whose `keep` flag is set.
    pub fn pool(&self, keep: &[bool]) -> Result<ClipPool> {
        if keep.len() != self.num_clips() {
            return Err(SimError::audio(
                "keep",
                format!(
                    "expected one flag per clip ({}), got {}",
                    self.num_clips(),
                    keep.len()
                ),
            ));
        }
        Ok(ClipPool::from_labels(
            &self.class_of_clip,
            keep,
            self.num_classes,
        ))
    }

    /// Checks that every clip `pool` lists under class c is a clip of class c in this bank.
    pub fn check_pool(&self, pool: &ClipPool) -> Result<()> {
        for (c, clips) in pool.by_class.iter().enumerate() {
            if let Some(&bad) = clips
                .iter()
                .find(|&&id| self.class_of(id) != Some(c as u32))
            {
                return Err(SimError::audio(
                    "clip_pool",
                    format!(
                        "clip {bad} listed under class {c} is not a clip of that class in the bank"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Shared, read-only inputs of all sensors of a batch.
#[derive(Debug)]
pub struct Resources {
    pub scenes: Vec<Arc<SceneEntry>>,
    pub bank: Arc<ClipBank>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bank_checks_name_the_field() {
        let ok = ClipBank::new(vec![0.1; 2 * WAVE_LEN], WAVE_LEN, &[0, 1], 2, 16000).unwrap();
        assert_eq!((ok.num_clips(), ok.num_classes()), (2, 2));
        assert_eq!(ok.clip(1).map(<[f32]>::len), Some(WAVE_LEN));
        assert!(ok.clip(2).is_none());
        let field = |e: SimError| match e {
            SimError::Audio { field, .. } => field,
            other => panic!("{other}"),
        };
        let e = ClipBank::new(vec![0.0; 800], 800, &[0], 1, 16000).unwrap_err();
        assert_eq!(field(e), "clip_len");
        let e = ClipBank::new(vec![0.0; WAVE_LEN], WAVE_LEN, &[0], 1, 44100).unwrap_err();
        assert_eq!(field(e), "sample_rate");
        let mut nan = vec![0.0; WAVE_LEN];
        nan[5] = f32::NAN;
        let e = ClipBank::new(nan, WAVE_LEN, &[0], 1, 16000).unwrap_err();
        assert_eq!(field(e), "clips");
        let e = ClipBank::new(vec![0.0; WAVE_LEN], WAVE_LEN, &[0, 1], 2, 16000).unwrap_err();
        assert_eq!(field(e), "clips");
        let e = ClipBank::labels(&[0, 3], 3).unwrap_err();
        assert_eq!(field(e), "class_ids");
        let e = ClipBank::labels(&[-1], 3).unwrap_err();
        assert_eq!(field(e), "class_ids");
        let e = ok.pool(&[true]).unwrap_err();
        assert_eq!(field(e), "keep");
        let pool = ClipPool {
            by_class: vec![vec![1], vec![]],
        };
        assert_eq!(field(ok.check_pool(&pool).unwrap_err()), "clip_pool");
        assert!(ok.check_pool(&ok.pool(&[true, true]).unwrap()).is_ok());
    }
}
