//! The one error type of the core. Every input error names the thing at fault and what was
//! expected; `python/mod.rs` maps each variant family to one Python exception class.

use std::path::PathBuf;

/// Errors returned by the savn core. Nothing in the core panics on user input.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A scene (file or value) is malformed: `field` is a JSON-pointer-like path.
    #[error("scene {scene}: field `{field}`: {reason}")]
    Scene {
        scene: String,
        field: String,
        reason: String,
    },
    /// A scene cannot host what was asked of it (too few nodes, sources cannot be placed...).
    #[error("scene {scene}: {reason}")]
    Infeasible { scene: String, reason: String },
    /// A configuration value is out of range or unknown.
    #[error("config `{field}`: {reason}")]
    Config { field: String, reason: String },
    /// An episode dataset file is malformed or truncated.
    #[error("dataset {path}: {reason}")]
    Dataset { path: PathBuf, reason: String },
    /// An action array or value is invalid.
    #[error("actions: {reason}")]
    Action { reason: String },
    /// Audio input (clip, sample rate, waveform) is invalid.
    #[error("audio `{field}`: {reason}")]
    Audio { field: String, reason: String },
    /// A vision request is invalid (resolution, field of view, camera pose).
    #[error("vision `{field}`: {reason}")]
    Vision { field: String, reason: String },
    /// A node id, pose or position argument is invalid.
    #[error("`{field}`: {reason}")]
    Argument { field: String, reason: String },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An internal invariant failed (a bug in savn, not in the input).
    #[error("internal error: {0}")]
    Internal(String),
    /// The call was interrupted (Ctrl-C) before it finished; nothing was written.
    #[error("interrupted")]
    Interrupted,
}

pub type Result<T, E = SimError> = std::result::Result<T, E>;

impl SimError {
    pub fn scene(
        scene: impl Into<String>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        SimError::Scene {
            scene: scene.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        SimError::Config {
            field: field.into(),
            reason: reason.into(),
        }
    }
    pub fn argument(field: impl Into<String>, reason: impl Into<String>) -> Self {
        SimError::Argument {
            field: field.into(),
            reason: reason.into(),
        }
    }
    pub fn audio(field: impl Into<String>, reason: impl Into<String>) -> Self {
        SimError::Audio {
            field: field.into(),
            reason: reason.into(),
        }
    }
    pub fn vision(field: impl Into<String>, reason: impl Into<String>) -> Self {
        SimError::Vision {
            field: field.into(),
            reason: reason.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.into(),
            source,
        }
    }
}
