//! Reading candump logs (`candump -l` / `candump -L`: `(1700000000.123456) can0 2A5#0000...`,
//! and candump's default screen form `can0  2A5   [8]  00 00 ...`), to replay recorded
//! traffic through the decoder.

use crate::protocol::CanFrame;

/// One logged frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedFrame {
    /// Timestamp, s (None in the screen form).
    pub time_s: Option<f64>,
    /// Interface name.
    pub interface: String,
    /// The frame.
    pub frame: CanFrame,
}

/// Why a line is not a frame.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("candump line {line}: {message}")]
pub struct CandumpError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

fn hex_bytes(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) || s.len() > 16 {
        return None;
    }
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok()).collect()
}

fn parse_line(text: &str) -> Result<Option<LoggedFrame>, String> {
    let t = text.trim();
    if t.is_empty() || t.starts_with('#') {
        return Ok(None);
    }
    let mut words = t.split_whitespace();
    let first = words.next().unwrap_or_default();
    if let Some(stamp) = first.strip_prefix('(').and_then(|s| s.strip_suffix(')')) {
        // Log form: (time) iface ID#DATA
        let time = stamp.parse::<f64>().map_err(|_| format!("bad timestamp {stamp:?}"))?;
        let iface = words.next().ok_or("no interface")?;
        let frame = words.next().ok_or("no frame")?;
        let (id, data) = frame.split_once('#').ok_or_else(|| format!("{frame:?} has no '#'"))?;
        if id.len() > 3 {
            return Err(format!("{id} is not a standard 11-bit ID"));
        }
        let id = u16::from_str_radix(id, 16).map_err(|_| format!("bad ID {id:?}"))?;
        if data.starts_with('R') {
            return Ok(None); // remote frames: not in the Piper protocol
        }
        let data = hex_bytes(data).ok_or_else(|| format!("bad data {data:?}"))?;
        return Ok(Some(LoggedFrame { time_s: Some(time), interface: iface.into(), frame: CanFrame::new(id, &data) }));
    }
    // Screen form: iface ID [n] b0 b1 ...
    let iface = first;
    let id = words.next().ok_or("no ID")?;
    let id = u16::from_str_radix(id, 16).map_err(|_| format!("bad ID {id:?}"))?;
    let len = words.next().ok_or("no length")?;
    let n: usize = len
        .strip_prefix('[')
        .and_then(|s| s.strip_suffix(']'))
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| format!("bad length {len:?}"))?;
    let data: Vec<u8> =
        words.map(|w| u8::from_str_radix(w, 16).map_err(|_| format!("bad byte {w:?}"))).collect::<Result<_, _>>()?;
    if data.len() != n || n > 8 {
        return Err(format!("{} bytes for length {n}", data.len()));
    }
    Ok(Some(LoggedFrame { time_s: None, interface: iface.into(), frame: CanFrame::new(id, &data) }))
}

/// Parses a whole log; blank and `#` lines are skipped, any other bad line is an error
/// naming its line number.
pub fn parse(text: &str) -> Result<Vec<LoggedFrame>, CandumpError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        match parse_line(line) {
            Ok(Some(f)) => out.push(f),
            Ok(None) => {}
            Err(message) => return Err(CandumpError { line: i + 1, message }),
        }
    }
    Ok(out)
}
