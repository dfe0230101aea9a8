//! LCM log files through LCM's own event-log API (`lcm/eventlog.h`): read the next event, seek
//! to a timestamp, write events. These are the files `lcm-logger` writes and `lcm-logplayer`
//! plays.
//!
//! ```no_run
//! use nodes::lcm::eventlog::{EventLog, LogEvent};
//! let mut w = EventLog::create("/tmp/x.lcmlog").unwrap();
//! w.write(&LogEvent { eventnum: 0, timestamp: 1_000, channel: "A".into(), data: vec![1, 2] }).unwrap();
//! drop(w);
//! let mut r = EventLog::open("/tmp/x.lcmlog").unwrap();
//! let ev = r.read_next().unwrap().unwrap();
//! assert_eq!(ev.channel, "A");
//! ```

use super::{ffi, LcmError};
use std::ffi::{c_void, CString};
use std::path::Path;
use std::ptr::NonNull;

/// One event of a log: when it was received (µs), on which channel, and the payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogEvent {
    /// Sequence number in the file (LCM renumbers on write).
    pub eventnum: i64,
    /// Receive time in µs since the Unix epoch.
    pub timestamp: i64,
    /// Channel name.
    pub channel: String,
    /// Message bytes.
    pub data: Vec<u8>,
}

/// An open LCM log file, for reading or for writing.
pub struct EventLog {
    raw: NonNull<ffi::lcm_eventlog_t>,
    path: String,
}

// SAFETY: an lcm_eventlog_t is a FILE* plus a counter; we only use it through &mut self.
unsafe impl Send for EventLog {}

impl std::fmt::Debug for EventLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventLog").field("path", &self.path).finish()
    }
}

impl EventLog {
    fn open_mode(path: &Path, mode: &str) -> Result<Self, LcmError> {
        let p = path.display().to_string();
        let err = |what: String| LcmError::EventLog { path: p.clone(), what };
        let c = CString::new(p.as_bytes()).map_err(|_| err("path contains a NUL byte".into()))?;
        let m = CString::new(mode).expect("mode");
        // SAFETY: valid C strings for the duration of the call.
        let raw = unsafe { ffi::lcm_eventlog_create(c.as_ptr(), m.as_ptr()) };
        let raw = NonNull::new(raw).ok_or_else(|| {
            err(format!(
                "cannot open for {} ({})",
                if mode == "r" { "reading" } else { "writing" },
                std::io::Error::last_os_error()
            ))
        })?;
        Ok(Self { raw, path: p })
    }

    /// Opens an existing log for reading.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, LcmError> {
        Self::open_mode(path.as_ref(), "r")
    }

    /// Creates (truncates) a log for writing.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, LcmError> {
        Self::open_mode(path.as_ref(), "w")
    }

    /// Opens a log for appending.
    pub fn append(path: impl AsRef<Path>) -> Result<Self, LcmError> {
        Self::open_mode(path.as_ref(), "a")
    }

    /// The file's path.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Reads the next event; `Ok(None)` at the end of the file (LCM's reader also stops at a
    /// truncated final event).
    pub fn read_next(&mut self) -> Result<Option<LogEvent>, LcmError> {
        // SAFETY: raw is live; the returned event is freed below.
        let ev = unsafe { ffi::lcm_eventlog_read_next_event(self.raw.as_ptr()) };
        if ev.is_null() {
            return Ok(None);
        }
        // SAFETY: LCM returned a fully initialised event with channellen/datalen bytes.
        let out = unsafe {
            let e = &*ev;
            let bad = e.channellen < 0 || e.datalen < 0 || e.channel.is_null();
            let r = if bad {
                Err(LcmError::EventLog {
                    path: self.path.clone(),
                    what: format!("corrupt event #{} (negative lengths)", e.eventnum),
                })
            } else {
                let ch = std::slice::from_raw_parts(e.channel as *const u8, e.channellen as usize);
                let data = if e.datalen == 0 || e.data.is_null() {
                    Vec::new()
                } else {
                    std::slice::from_raw_parts(e.data as *const u8, e.datalen as usize).to_vec()
                };
                match std::str::from_utf8(ch) {
                    Ok(ch) => Ok(Some(LogEvent {
                        eventnum: e.eventnum,
                        timestamp: e.timestamp,
                        channel: ch.to_owned(),
                        data,
                    })),
                    Err(_) => Err(LcmError::EventLog {
                        path: self.path.clone(),
                        what: format!("event #{}: channel name is not UTF-8", e.eventnum),
                    }),
                }
            };
            ffi::lcm_eventlog_free_event(ev);
            r
        };
        out
    }

    /// Positions the reader at the first event with timestamp ≥ `utime` (LCM's bisection search).
    pub fn seek_to_timestamp(&mut self, utime: i64) -> Result<(), LcmError> {
        // SAFETY: raw is live.
        let code = unsafe { ffi::lcm_eventlog_seek_to_timestamp(self.raw.as_ptr(), utime) };
        if code != 0 {
            return Err(LcmError::EventLog {
                path: self.path.clone(),
                what: format!("seek to timestamp {utime} failed"),
            });
        }
        Ok(())
    }

    /// Appends an event (LCM assigns the event number itself).
    pub fn write(&mut self, ev: &LogEvent) -> Result<(), LcmError> {
        super::check_channel(&ev.channel)?;
        let mut channel = ev.channel.clone().into_bytes();
        let mut data = ev.data.clone();
        let mut raw_ev = ffi::lcm_eventlog_event_t {
            eventnum: ev.eventnum,
            timestamp: ev.timestamp,
            channellen: channel.len() as i32,
            datalen: data.len() as i32,
            channel: channel.as_mut_ptr() as *mut _,
            data: data.as_mut_ptr() as *mut c_void,
        };
        // SAFETY: raw is live; the event's buffers outlive the call; LCM only reads them.
        let code = unsafe { ffi::lcm_eventlog_write_event(self.raw.as_ptr(), &mut raw_ev) };
        if code != 0 {
            return Err(LcmError::EventLog {
                path: self.path.clone(),
                what: format!("write failed ({})", std::io::Error::last_os_error()),
            });
        }
        Ok(())
    }

    /// Reads every remaining event.
    pub fn read_all(&mut self) -> Result<Vec<LogEvent>, LcmError> {
        let mut v = Vec::new();
        while let Some(e) = self.read_next()? {
            v.push(e);
        }
        Ok(v)
    }
}

impl Drop for EventLog {
    fn drop(&mut self) {
        // SAFETY: raw is live and not used after this (flushes and closes the FILE*).
        unsafe { ffi::lcm_eventlog_destroy(self.raw.as_ptr()) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_read_seek_roundtrip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.lcmlog");
        let events: Vec<LogEvent> = (0..50)
            .map(|i| LogEvent {
                eventnum: i,
                timestamp: 1_000_000 + i * 10_000,
                channel: format!("CH{}", i % 3),
                data: (0..(i as u8)).collect(),
            })
            .collect();
        {
            let mut w = EventLog::create(&path).unwrap();
            for e in &events {
                w.write(e).unwrap();
            }
        }
        let mut r = EventLog::open(&path).unwrap();
        assert_eq!(r.read_all().unwrap(), events);
        r.seek_to_timestamp(1_000_000 + 25 * 10_000).unwrap();
        let e = r.read_next().unwrap().unwrap();
        // LCM's seek lands at or just before the requested time; never after it.
        assert!(
            e.timestamp <= 1_000_000 + 25 * 10_000 && e.timestamp >= 1_000_000 + 20 * 10_000,
            "{}",
            e.timestamp
        );
    }

    #[test]
    fn missing_file_is_a_named_error() {
        let err = EventLog::open("/nonexistent/dir/x.lcmlog").unwrap_err().to_string();
        assert!(err.contains("/nonexistent/dir/x.lcmlog") && err.contains("reading"), "{err}");
    }

    #[test]
    fn truncated_log_reads_complete_events_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.lcmlog");
        {
            let mut w = EventLog::create(&path).unwrap();
            for i in 0..3 {
                w.write(&LogEvent { eventnum: i, timestamp: i, channel: "X".into(), data: vec![7; 100] })
                    .unwrap();
            }
        }
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
        let mut r = EventLog::open(&path).unwrap();
        assert_eq!(r.read_all().unwrap().len(), 2);
    }
}
