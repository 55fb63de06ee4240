//! Log output for a terminal or for systemd's journal: under systemd (stderr is the stream named by
//! `$JOURNAL_STREAM`) every line carries its syslog priority as a `<N>` prefix, which journald turns
//! into the entry's PRIORITY (sd-daemon(3)), so `journalctl -p warning` shows a brake alarm.
//!
//! The prefix goes on every line of an event (journald reads each line as an entry). Elsewhere the
//! output is plain (ANSI colours only on a terminal).

use std::io::{IsTerminal, Write};
use std::os::fd::AsFd;
use std::os::unix::fs::MetadataExt;

use tracing::{Level, Metadata};
use tracing_subscriber::fmt::MakeWriter;

/// The syslog priority of a tracing level: ERROR → 3 (err), WARN → 4 (warning), INFO → 6 (info),
/// DEBUG and TRACE → 7 (debug).
pub fn syslog_priority(level: &Level) -> u8 {
    match *level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

/// Parses `$JOURNAL_STREAM` (`<device>:<inode>`, decimal).
pub fn parse_journal_stream(value: &str) -> Option<(u64, u64)> {
    let (dev, ino) = value.trim().split_once(':')?;
    Some((dev.parse().ok()?, ino.parse().ok()?))
}

/// Whether stderr is the journal stream systemd connected (`$JOURNAL_STREAM` names stderr's device
/// and inode). A stderr redirected elsewhere by a child of the service keeps plain output.
pub fn stderr_is_journal() -> bool {
    let Some((dev, ino)) = std::env::var("JOURNAL_STREAM")
        .ok()
        .as_deref()
        .and_then(parse_journal_stream)
    else {
        return false;
    };
    let Ok(fd) = std::io::stderr().as_fd().try_clone_to_owned() else {
        return false;
    };
    match std::fs::File::from(fd).metadata() {
        Ok(m) => m.dev() == dev && m.ino() == ino,
        Err(_) => false,
    }
}

/// `text` with `<priority>` before each line.
pub fn prefix_lines(priority: u8, text: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len() + 8);
    for line in text.split_inclusive(|b| *b == b'\n') {
        out.extend_from_slice(format!("<{priority}>").as_bytes());
        out.extend_from_slice(line);
    }
    out
}

/// A [`MakeWriter`] for stderr that prefixes each event's lines with its syslog priority.
#[derive(Debug, Clone, Copy, Default)]
pub struct PriorityStderr;

/// One event's text, written to stderr with its priority prefix when dropped (in one `write_all`,
/// so lines of concurrent events do not interleave).
#[derive(Debug)]
pub struct PriorityLine {
    priority: u8,
    buf: Vec<u8>,
}

impl Write for PriorityLine {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(data);
        Ok(data.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for PriorityLine {
    fn drop(&mut self) {
        if !self.buf.is_empty() {
            // Nowhere to report a failed log write: stderr is the report channel itself.
            let _ = std::io::stderr()
                .lock()
                .write_all(&prefix_lines(self.priority, &self.buf));
        }
    }
}

impl<'a> MakeWriter<'a> for PriorityStderr {
    type Writer = PriorityLine;
    fn make_writer(&'a self) -> PriorityLine {
        PriorityLine {
            priority: 6,
            buf: Vec::new(),
        }
    }
    fn make_writer_for(&'a self, meta: &Metadata<'_>) -> PriorityLine {
        PriorityLine {
            priority: syslog_priority(meta.level()),
            buf: Vec::new(),
        }
    }
}

/// Installs the global tracing subscriber: `RUST_LOG` or `info` (iceoryx2's own logger at error);
/// `<N>`-prefixed lines without timestamps (the journal has its own) when stderr is the journal,
/// plain lines otherwise.
pub fn init() {
    use tracing_subscriber::{EnvFilter, fmt, prelude::*};
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("info,iceoryx2_bb_loggers=error"));
    let journal = stderr_is_journal();
    let journal_layer = journal.then(|| {
        fmt::layer()
            .without_time()
            .with_ansi(false)
            .with_writer(PriorityStderr)
    });
    let plain_layer = (!journal).then(|| {
        fmt::layer()
            .with_writer(std::io::stderr)
            .with_ansi(std::io::stderr().is_terminal())
    });
    tracing_subscriber::registry()
        .with(filter)
        .with(journal_layer)
        .with(plain_layer)
        .init();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn journal_stream_parses_device_and_inode() {
        assert_eq!(parse_journal_stream("8:12345"), Some((8, 12345)));
        assert_eq!(parse_journal_stream("8:"), None);
        assert_eq!(parse_journal_stream("x:1"), None);
    }

    #[test]
    fn every_line_of_an_event_gets_the_prefix() {
        assert_eq!(prefix_lines(4, b"a\nb\n"), b"<4>a\n<4>b\n");
        assert_eq!(prefix_lines(3, b"no newline"), b"<3>no newline");
    }

    #[test]
    fn warnings_and_errors_are_above_info() {
        assert_eq!(syslog_priority(&Level::ERROR), 3);
        assert_eq!(syslog_priority(&Level::WARN), 4);
        assert_eq!(syslog_priority(&Level::INFO), 6);
        assert_eq!(syslog_priority(&Level::TRACE), 7);
    }
}
