//! The JSON-lines metrics log of a run: one object per line, written and flushed as it happens.
//!
//! `{"kind": "train", "step", "epoch", "lr", "grad_norm", "loss", "terms": {name: value}, "steps_per_s"}`
//! every `log_every` steps, `{"kind": "val", "step", "metrics": {name: value}, "ema_metrics"}` after each
//! validation (`ema_metrics` with an EMA). On resume the log is cut back to the checkpoint's step (a
//! killed run may have logged past it, and its last line may be partial), so a resumed run's log
//! reads like an uninterrupted one's.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::TrainError;
use crate::fs::write_atomic;

pub struct MetricsLog {
    path: PathBuf,
    file: File,
}

impl MetricsLog {
    /// A new, empty log at `path` (replacing any old one).
    pub fn create(path: &Path) -> Result<MetricsLog, TrainError> {
        let file =
            File::create(path).map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
        Ok(MetricsLog { path: path.to_path_buf(), file })
    }

    /// The log at `path` without the lines after `step` (and without unreadable ones), reopened for
    /// appending; the cut is written atomically.
    pub fn resume(path: &Path, step: u64) -> Result<MetricsLog, TrainError> {
        let io = |source| TrainError::Io { path: path.to_path_buf(), source };
        let kept: String = match read_log(path) {
            Ok(lines) => lines
                .iter()
                .filter(|line| line["step"].as_u64().is_some_and(|s| s <= step))
                .map(|line| format!("{line}\n"))
                .collect(),
            Err(TrainError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                String::new()
            }
            Err(e) => return Err(e),
        };
        write_atomic(path, kept.as_bytes())?;
        let file = OpenOptions::new().append(true).open(path).map_err(io)?;
        Ok(MetricsLog { path: path.to_path_buf(), file })
    }

    pub fn write(&mut self, line: &Value) -> Result<(), TrainError> {
        let io = |source| TrainError::Io { path: self.path.clone(), source };
        writeln!(self.file, "{line}").map_err(io)?;
        self.file.flush().map_err(io)
    }
}

/// Every line of the log at `path` that parses as a JSON object, in order.
pub fn read_log(path: &Path) -> Result<Vec<Value>, TrainError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
    Ok(text
        .lines()
        .filter_map(|line| serde_json::from_str::<Value>(line).ok())
        .filter(Value::is_object)
        .collect())
}
