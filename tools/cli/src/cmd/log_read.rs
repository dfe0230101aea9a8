//! A strict reader of LCM log files for the `cdsp log` tools, in pure Rust.
//!
//! LCM's own reader (`lcm_eventlog_read_next_event`, which [`nodes::lcm::eventlog`] binds) scans
//! forward for the next event marker, so it silently skips garbage, and it returns the same NULL
//! at a clean end, a truncated last event and a corrupt header: a file that is not a log reads as
//! an empty log. The tools need to tell these apart and say where a file stops making sense, so
//! they read the format themselves (no header; each event is `u32 0xEDA1DA01, i64 event number,
//! i64 timestamp µs, i32 channel length, i32 data length, channel, data`, big-endian).
//!
//! Strict mode (the default) accepts only a complete log: every event starts with the marker
//! exactly where the previous one ended, its lengths are within LCM's limits and its bytes are
//! all there. The first violation is a [`LogReadError`] naming the file and the byte offset.
//! An empty file is a log with no events (what `lcm-logger` leaves when it heard nothing).
//! Lenient mode reads what it can: at a violation it records a [`Damage`] (the skipped byte
//! range and why) and resynchronises on the next marker that starts a plausible event, i.e. one
//! whose bytes are all there and which is followed by another marker or the end of the file
//! (LCM's reader makes the same check after each event).
//!
//! ```no_run
//! # use std::path::Path;
//! # fn f() -> Result<(), Box<dyn std::error::Error>> {
//! let mut r = crate::cmd::log_read::LogReader::open(Path::new("session.lcmlog"), false)?;
//! while let Some((offset, ev)) = r.next_event()? {
//!     println!("{offset}: {} {} bytes", ev.channel, ev.data.len());
//! }
//! # Ok(()) }
//! ```

use nodes::lcm::eventlog::LogEvent;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// The marker that starts every event.
pub const EVENT_MARKER: u32 = 0xEDA1_DA01;
/// Bytes of an event before its channel name.
const HEADER_LEN: u64 = 28;
/// Channel lengths LCM's reader accepts (1 to 999 bytes).
const MAX_LOG_CHANNEL_LEN: i32 = 999;

/// Why a file is not (or stops being) a complete LCM log.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: is a directory, not an LCM log file")]
    Directory { path: PathBuf },
    #[error("{path}: {problem}")]
    Bad { path: PathBuf, problem: Problem },
}

impl LogReadError {
    /// The byte offset where the file stops making sense, if that is the problem.
    #[cfg(test)]
    pub fn offset(&self) -> Option<u64> {
        match self {
            LogReadError::Bad { problem, .. } => Some(problem.offset),
            _ => None,
        }
    }
}

/// A violation of the log format at a byte offset.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} (at byte {offset})")]
pub struct Problem {
    /// Where the file stops making sense.
    pub offset: u64,
    /// What is wrong there.
    pub what: String,
}

/// Bytes a lenient read skipped, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// First skipped byte.
    pub from: u64,
    /// One past the last skipped byte (the next event read, or the end of the file).
    pub to: u64,
    /// The problem found at `from`.
    pub problem: Problem,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "bytes {}..{} skipped: {}", self.from, self.to, self.problem)
    }
}

/// An event with where it starts and ends in the file.
type Located = (u64, u64, LogEvent);
/// One event parsed, or the format problem found where it should be.
type Parsed = Result<Located, Problem>;

/// A reader over any seekable byte source (a file, or a `Cursor` in tests).
pub struct LogReader<R> {
    src: R,
    path: PathBuf,
    len: u64,
    /// Offset of the next event.
    pos: u64,
    /// Where the source is positioned.
    src_at: u64,
    /// Events returned so far (for messages).
    count: u64,
    /// Where the previous event started (for messages).
    prev_start: Option<u64>,
    lenient: bool,
    damage: Vec<Damage>,
}

impl LogReader<BufReader<File>> {
    /// Opens `path`; a missing file, a directory or an unreadable file is an error naming it.
    pub fn open(path: &Path, lenient: bool) -> Result<Self, LogReadError> {
        let io = |source| LogReadError::Io { path: path.to_owned(), source };
        let meta = std::fs::metadata(path).map_err(io)?;
        if meta.is_dir() {
            return Err(LogReadError::Directory { path: path.to_owned() });
        }
        let f = File::open(path).map_err(io)?;
        LogReader::new(BufReader::with_capacity(1 << 16, f), path, lenient)
    }
}

impl<R: Read + Seek> LogReader<R> {
    /// A reader over `src`, named `path` in messages.
    pub fn new(mut src: R, path: &Path, lenient: bool) -> Result<Self, LogReadError> {
        let io = |source| LogReadError::Io { path: path.to_owned(), source };
        let len = src.seek(SeekFrom::End(0)).map_err(io)?;
        src.seek(SeekFrom::Start(0)).map_err(io)?;
        Ok(Self {
            src,
            path: path.to_owned(),
            len,
            pos: 0,
            src_at: 0,
            count: 0,
            prev_start: None,
            lenient,
            damage: Vec::new(),
        })
    }

    /// The file's name as given.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What a lenient read skipped so far (always empty in strict mode).
    pub fn damage(&self) -> &[Damage] {
        &self.damage
    }

    /// The next event and its byte offset; `Ok(None)` at the end of the file. Strict: the first
    /// format violation is an error. Lenient: violations are recorded in [`Self::damage`].
    pub fn next_event(&mut self) -> Result<Option<(u64, LogEvent)>, LogReadError> {
        if self.pos >= self.len {
            return Ok(None);
        }
        match self.parse_at(self.pos)? {
            Ok(ev) => Ok(Some(self.accept(ev))),
            Err(problem) if !self.lenient => Err(LogReadError::Bad { path: self.path.clone(), problem }),
            Err(problem) => {
                let from = self.pos;
                let next = self.resync(from + 1)?;
                let to = next.as_ref().map_or(self.len, |(at, _, _)| *at);
                self.damage.push(Damage { from, to, problem });
                Ok(next.map(|ev| self.accept(ev)))
            }
        }
    }

    /// Every remaining event.
    pub fn read_all(&mut self) -> Result<Vec<(u64, LogEvent)>, LogReadError> {
        let mut v = Vec::new();
        while let Some(e) = self.next_event()? {
            v.push(e);
        }
        Ok(v)
    }

    fn accept(&mut self, (at, end, ev): Located) -> (u64, LogEvent) {
        self.prev_start = Some(at);
        self.pos = end;
        self.count += 1;
        (at, ev)
    }

    /// The first plausible event at or after `from`: a marker, a complete event, then another
    /// marker or the end of the file.
    fn resync(&mut self, from: u64) -> Result<Option<Located>, LogReadError> {
        let mut at = from;
        while let Some(m) = self.find_marker(at)? {
            if let Ok(ev) = self.parse_at(m)? {
                let end = ev.1;
                if end == self.len || self.marker_at(end)? {
                    return Ok(Some(ev));
                }
            }
            at = m + 1;
        }
        Ok(None)
    }

    fn find_marker(&mut self, from: u64) -> Result<Option<u64>, LogReadError> {
        if from >= self.len {
            return Ok(None);
        }
        self.seek(from)?;
        let mut window = 0u32;
        let mut seen = 0u64;
        let mut buf = [0u8; 8192];
        let mut at = from;
        loop {
            let n = self.src.read(&mut buf).map_err(|e| self.io(e))?;
            self.src_at += n as u64;
            if n == 0 {
                return Ok(None);
            }
            for &b in &buf[..n] {
                window = (window << 8) | b as u32;
                seen += 1;
                at += 1;
                if seen >= 4 && window == EVENT_MARKER {
                    return Ok(Some(at - 4));
                }
            }
        }
    }

    fn marker_at(&mut self, at: u64) -> Result<bool, LogReadError> {
        if at + 4 > self.len {
            return Ok(false);
        }
        self.seek(at)?;
        let mut b = [0u8; 4];
        self.read_exact(&mut b)?;
        Ok(u32::from_be_bytes(b) == EVENT_MARKER)
    }

    /// Parses the event at `at`: `Ok(Ok((at, end, event)))`, or the problem found there. I/O
    /// failures are the outer error.
    fn parse_at(&mut self, at: u64) -> Result<Parsed, LogReadError> {
        let bad = |offset: u64, what: String| Ok(Err(Problem { offset, what }));
        let left = self.len - at;
        let which = format!("event #{}", self.count);
        let after = match self.prev_start {
            Some(s) if s < at => format!(" after the event that starts at byte {s}"),
            _ => String::new(),
        };
        if left < 4 {
            return bad(at, format!("truncated: {left} stray bytes where {which} should start{after}"));
        }
        self.seek(at)?;
        let mut head = [0u8; HEADER_LEN as usize];
        let got = self.read_up_to(&mut head)?;
        let marker = u32::from_be_bytes(head[0..4].try_into().expect("4"));
        if marker != EVENT_MARKER {
            let hex: Vec<String> = head[..4].iter().map(|b| format!("{b:02x}")).collect();
            let what = if at == 0 {
                format!(
                    "not an LCM log: it starts with bytes {}, not the event marker ed a1 da 01",
                    hex.join(" ")
                )
            } else {
                format!("corrupt: expected the event marker ed a1 da 01{after}, found {}", hex.join(" "))
            };
            return bad(at, what);
        }
        if (got as u64) < HEADER_LEN {
            return bad(
                at,
                format!(
                    "truncated: the header of {which} needs {HEADER_LEN} bytes, the file ends after {got}"
                ),
            );
        }
        let i64_at = |i: usize| i64::from_be_bytes(head[i..i + 8].try_into().expect("8"));
        let i32_at = |i: usize| i32::from_be_bytes(head[i..i + 4].try_into().expect("4"));
        let (eventnum, timestamp, clen, dlen) = (i64_at(4), i64_at(12), i32_at(20), i32_at(24));
        if !(1..=MAX_LOG_CHANNEL_LEN).contains(&clen) {
            return bad(
                at + 20,
                format!("corrupt: {which} has channel length {clen} (LCM allows 1 to {MAX_LOG_CHANNEL_LEN})"),
            );
        }
        if dlen < 0 {
            return bad(at + 24, format!("corrupt: {which} has a negative data length {dlen}"));
        }
        let body = clen as u64 + dlen as u64;
        if body > left - HEADER_LEN {
            return bad(
                at,
                format!(
                    "truncated: {which} declares {clen} channel and {dlen} data bytes, the file ends {} bytes short",
                    body - (left - HEADER_LEN)
                ),
            );
        }
        let mut channel = vec![0u8; clen as usize];
        self.read_exact(&mut channel)?;
        let Ok(channel) = String::from_utf8(channel) else {
            return bad(at + HEADER_LEN, format!("corrupt: the channel name of {which} is not UTF-8"));
        };
        // The length was checked against the file's size above, so this allocation is bounded.
        let mut data = vec![0u8; dlen as usize];
        self.read_exact(&mut data)?;
        let end = at + HEADER_LEN + body;
        Ok(Ok((at, end, LogEvent { eventnum, timestamp, channel, data })))
    }

    fn read_up_to(&mut self, buf: &mut [u8]) -> Result<usize, LogReadError> {
        let mut got = 0;
        while got < buf.len() {
            match self.src.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => {
                    got += n;
                    self.src_at += n as u64;
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io(e)),
            }
        }
        Ok(got)
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> Result<(), LogReadError> {
        self.src.read_exact(buf).map_err(|e| self.io(e))?;
        self.src_at += buf.len() as u64;
        Ok(())
    }

    /// Moves to `at`; reading on from where the last read ended keeps `BufReader`'s buffer
    /// (a seek would drop it and cost a system call per event).
    fn seek(&mut self, at: u64) -> Result<(), LogReadError> {
        if at != self.src_at {
            self.src.seek(SeekFrom::Start(at)).map_err(|e| self.io(e))?;
            self.src_at = at;
        }
        Ok(())
    }

    fn io(&self, source: std::io::Error) -> LogReadError {
        LogReadError::Io { path: self.path.clone(), source }
    }
}

/// Encodes one event in the log format (what `lcm_eventlog_write_event` writes, with the given
/// event number): `cdsp replay --out` writes with it, and tests build damaged files with it.
pub fn encode_event(eventnum: i64, timestamp: i64, channel: &str, data: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(28 + channel.len() + data.len());
    v.extend_from_slice(&EVENT_MARKER.to_be_bytes());
    v.extend_from_slice(&eventnum.to_be_bytes());
    v.extend_from_slice(&timestamp.to_be_bytes());
    v.extend_from_slice(&(channel.len() as i32).to_be_bytes());
    v.extend_from_slice(&(data.len() as i32).to_be_bytes());
    v.extend_from_slice(channel.as_bytes());
    v.extend_from_slice(data);
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn log(n: usize) -> (Vec<u8>, Vec<u64>) {
        let mut bytes = Vec::new();
        let mut starts = Vec::new();
        for i in 0..n {
            starts.push(bytes.len() as u64);
            bytes.extend(encode_event(i as i64, 1_000 * i as i64, &format!("CH{}", i % 2), &[i as u8; 10]));
        }
        (bytes, starts)
    }

    type Read = Result<Vec<(u64, LogEvent)>, LogReadError>;

    fn read(bytes: &[u8], lenient: bool) -> (Read, Vec<Damage>) {
        let mut r = LogReader::new(Cursor::new(bytes.to_vec()), Path::new("x.lcmlog"), lenient).unwrap();
        let out = r.read_all();
        (out, r.damage().to_vec())
    }

    #[test]
    fn a_complete_log_reads_whole_with_offsets() {
        let (bytes, starts) = log(5);
        let (evs, dmg) = read(&bytes, false);
        let evs = evs.unwrap();
        assert!(dmg.is_empty());
        assert_eq!(evs.iter().map(|e| e.0).collect::<Vec<_>>(), starts);
        assert_eq!(evs[3].1.channel, "CH1");
        assert_eq!(evs[3].1.timestamp, 3_000);
        assert_eq!(evs[3].1.data, vec![3u8; 10]);
        assert!(read(&[], false).0.unwrap().is_empty(), "an empty file is a log without events");
    }

    #[test]
    fn a_file_that_is_not_a_log_names_its_first_bytes() {
        let e = read(b"<!DOCTYPE html><html></html>", false).0.unwrap_err();
        assert_eq!(e.offset(), Some(0));
        let m = e.to_string();
        assert!(m.starts_with("x.lcmlog: not an LCM log") && m.contains("3c 21 44 4f"), "{m}");
    }

    #[test]
    fn truncation_inside_the_last_event_is_an_error_at_its_start() {
        let (bytes, starts) = log(3);
        for cut in [1, 5, 20, 30] {
            let e = read(&bytes[..bytes.len() - cut], false).0.unwrap_err();
            assert_eq!(e.offset(), Some(starts[2]), "cut {cut}: {e}");
            assert!(e.to_string().contains("truncated"), "{e}");
        }
        // Cut inside the header (fewer than 28 bytes of the last event left).
        let e = read(&bytes[..starts[2] as usize + 10], false).0.unwrap_err();
        assert!(e.to_string().contains("header of event #2"), "{e}");
        // Fewer bytes than a marker.
        let e = read(&bytes[..starts[2] as usize + 2], false).0.unwrap_err();
        assert!(e.to_string().contains("2 stray bytes"), "{e}");
        // Lenient: the complete events, and the damage to the end.
        let (evs, dmg) = read(&bytes[..bytes.len() - 5], true);
        assert_eq!(evs.unwrap().len(), 2);
        assert_eq!(dmg.len(), 1);
        assert_eq!((dmg[0].from, dmg[0].to), (starts[2], bytes.len() as u64 - 5));
    }

    #[test]
    fn corruption_mid_file_names_the_offset_and_lenient_resynchronises() {
        let (mut bytes, starts) = log(6);
        // Overwrite the marker of event 2 and a byte of its header.
        bytes[starts[2] as usize] = 0x00;
        let e = read(&bytes, false).0.unwrap_err();
        assert_eq!(e.offset(), Some(starts[2]));
        let m = e.to_string();
        assert!(m.contains("corrupt") && m.contains(&format!("starts at byte {}", starts[1])), "{m}");
        let (evs, dmg) = read(&bytes, true);
        let evs = evs.unwrap();
        assert_eq!(evs.iter().map(|e| e.1.eventnum).collect::<Vec<_>>(), vec![0, 1, 3, 4, 5]);
        assert_eq!(dmg, vec![Damage { from: starts[2], to: starts[3], problem: e_problem(&e) }]);
    }

    fn e_problem(e: &LogReadError) -> Problem {
        match e {
            LogReadError::Bad { problem, .. } => problem.clone(),
            _ => panic!("{e}"),
        }
    }

    #[test]
    fn bad_lengths_are_corruption_not_allocations() {
        let (mut bytes, starts) = log(3);
        let s = starts[1] as usize;
        bytes[s + 24..s + 28].copy_from_slice(&i32::MAX.to_be_bytes());
        let e = read(&bytes, false).0.unwrap_err();
        assert_eq!(e.offset(), Some(starts[1]));
        assert!(e.to_string().contains("bytes short"), "{e}");
        bytes[s + 24..s + 28].copy_from_slice(&(-4i32).to_be_bytes());
        let e = read(&bytes, false).0.unwrap_err();
        assert_eq!(e.offset(), Some(starts[1] + 24));
        bytes[s + 20..s + 24].copy_from_slice(&0i32.to_be_bytes());
        let e = read(&bytes, false).0.unwrap_err();
        assert_eq!(e.offset(), Some(starts[1] + 20));
        assert!(e.to_string().contains("channel length 0"), "{e}");
    }

    #[test]
    fn a_shortened_data_length_is_caught_at_the_next_event() {
        // Event 1 claims 4 data bytes fewer than it has: the next "event" starts inside its data.
        let (mut bytes, starts) = log(3);
        let s = starts[1] as usize;
        bytes[s + 24..s + 28].copy_from_slice(&6i32.to_be_bytes());
        let e = read(&bytes, false).0.unwrap_err();
        assert_eq!(e.offset(), Some(starts[2] - 4));
        let (evs, dmg) = read(&bytes, true);
        assert_eq!(evs.unwrap().len(), 3, "event 1 (shortened) is read, then event 2 after resync");
        assert_eq!((dmg[0].from, dmg[0].to), (starts[2] - 4, starts[2]));
    }

    #[test]
    fn garbage_only_yields_nothing_leniently() {
        let (evs, dmg) = read(&[0x55; 100], true);
        assert!(evs.unwrap().is_empty());
        assert_eq!((dmg[0].from, dmg[0].to), (0, 100));
    }
}
