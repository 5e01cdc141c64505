//! The trajectory log of SPEC §7 (CSV, one row per control sample, SI units):
//!
//! ```text
//! t,move,q1,q2,q3,qd1,qd2,qd3,tau1,tau2,tau3,x,y,z,xd,yd,zd,tx,ty,tz,damping,payload
//! ```
//!
//! Numbers are written in the shortest form that reads back exactly (ryu), so a log read back
//! holds the same bits that were simulated.

use std::io::{self, BufRead, Write};

pub const HEADER: &str =
    "t,move,q1,q2,q3,qd1,qd2,qd3,tau1,tau2,tau3,x,y,z,xd,yd,zd,tx,ty,tz,damping,payload";

/// One control sample: the state at t_k and the torque applied from t_k to t_k+1.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LogRow {
    pub t: f64,
    pub move_index: u32,
    pub q: [f64; 3],
    pub qd: [f64; 3],
    pub tau: [f64; 3],
    pub tip: [f64; 3],
    pub tip_vel: [f64; 3],
    pub target: [f64; 3],
    pub damping: f64,
    pub payload: f64,
}

/// Formats one row (no newline) into `out`, reusing its capacity.
pub fn format_row(row: &LogRow, out: &mut String) {
    let mut buf = ryu::Buffer::new();
    let mut num = |out: &mut String, x: f64| {
        out.push(',');
        // ryu writes "NaN"/"inf" for non-finite values; the reader accepts them back.
        out.push_str(buf.format(x));
    };
    out.clear();
    out.push_str(ryu::Buffer::new().format(row.t));
    out.push(',');
    out.push_str(itoa::Buffer::new().format(row.move_index));
    for &x in row
        .q
        .iter()
        .chain(&row.qd)
        .chain(&row.tau)
        .chain(&row.tip)
        .chain(&row.tip_vel)
        .chain(&row.target)
    {
        num(out, x);
    }
    num(out, row.damping);
    num(out, row.payload);
}

/// Buffered CSV writer; `flush` on every exit path keeps what was written.
pub struct LogWriter<W: Write> {
    out: io::BufWriter<W>,
    line: String,
}

impl<W: Write> LogWriter<W> {
    pub fn new(inner: W) -> io::Result<Self> {
        let mut out = io::BufWriter::with_capacity(1 << 16, inner);
        writeln!(out, "{HEADER}")?;
        Ok(LogWriter {
            out,
            line: String::with_capacity(512),
        })
    }

    pub fn write(&mut self, row: &LogRow) -> io::Result<()> {
        format_row(row, &mut self.line);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// Creates a log file.
pub fn create(path: &std::path::Path) -> io::Result<LogWriter<std::fs::File>> {
    LogWriter::new(std::fs::File::create(path)?)
}

/// A log that could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("log I/O: {0}")]
    Io(#[from] io::Error),
    #[error("log header is not the SPEC §7 header")]
    Header,
    #[error("log line {line}: {problem}")]
    Row { line: usize, problem: String },
}

/// Parses one data line.
pub fn parse_row(line: &str) -> Result<LogRow, String> {
    let f: Vec<&str> = line.trim_end().split(',').collect();
    if f.len() != 22 {
        return Err(format!("{} fields, expected 22", f.len()));
    }
    let num = |i: usize| -> Result<f64, String> {
        f[i].parse::<f64>()
            .map_err(|_| format!("field {} ({:?}) is not a number", i + 1, f[i]))
    };
    let tri = |i: usize| -> Result<[f64; 3], String> { Ok([num(i)?, num(i + 1)?, num(i + 2)?]) };
    Ok(LogRow {
        t: num(0)?,
        move_index: f[1]
            .parse()
            .map_err(|_| format!("move ({:?}) is not an index", f[1]))?,
        q: tri(2)?,
        qd: tri(5)?,
        tau: tri(8)?,
        tip: tri(11)?,
        tip_vel: tri(14)?,
        target: tri(17)?,
        damping: num(20)?,
        payload: num(21)?,
    })
}

/// Reads a whole log.
pub fn read(reader: impl BufRead) -> Result<Vec<LogRow>, LogError> {
    let mut lines = reader.lines();
    match lines.next() {
        Some(Ok(h)) if h.trim_end() == HEADER => {}
        Some(Err(e)) => return Err(e.into()),
        _ => return Err(LogError::Header),
    }
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        let l = l?;
        if l.is_empty() {
            continue;
        }
        rows.push(parse_row(&l).map_err(|problem| LogError::Row {
            line: i + 2,
            problem,
        })?);
    }
    Ok(rows)
}

/// Reads a log file.
pub fn read_file(path: &std::path::Path) -> Result<Vec<LogRow>, LogError> {
    read(io::BufReader::new(std::fs::File::open(path)?))
}
