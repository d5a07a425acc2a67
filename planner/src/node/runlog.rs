//! The run log: one JSON line per tick ([`RunLogRecord`]), buffered.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::PlannerError;
use crate::node::controller::RunLogRecord;

/// A JSON Lines writer. Write errors are returned to the caller, which logs
/// and counts them and keeps the control loop running.
#[derive(Debug)]
pub struct RunLog {
    path: PathBuf,
    writer: BufWriter<File>,
    flush_every: u32,
    unflushed: u32,
}

impl RunLog {
    /// Creates (truncates) `path`; flushes every `flush_every` records.
    pub fn create(path: &Path, flush_every: u32) -> Result<Self, PlannerError> {
        let file = File::create(path).map_err(|e| PlannerError::File {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            flush_every: flush_every.max(1),
            unflushed: 0,
        })
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn error(&self, reason: impl ToString) -> PlannerError {
        PlannerError::File {
            path: self.path.clone(),
            reason: reason.to_string(),
        }
    }

    /// Appends one record as a line.
    pub fn write(&mut self, record: &RunLogRecord) -> Result<(), PlannerError> {
        serde_json::to_writer(&mut self.writer, record).map_err(|e| self.error(e))?;
        self.writer.write_all(b"\n").map_err(|e| self.error(e))?;
        self.unflushed += 1;
        if self.unflushed >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Flushes buffered records to the file.
    pub fn flush(&mut self) -> Result<(), PlannerError> {
        self.unflushed = 0;
        self.writer.flush().map_err(|e| self.error(e))
    }
}
