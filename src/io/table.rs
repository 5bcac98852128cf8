//! CSV files read by header name, and CSV writing, shared by the Ego-Exo4D CSV readers.
//!
//! Columns are found by name (in any order; extra columns are ignored), fields may be quoted,
//! lines may end in CRLF, and a UTF-8 byte-order mark is tolerated. Every error names the file,
//! the line (1-based, as an editor shows it) and the column.

use crate::error::{Error, Result};
use crate::io::atomic::AtomicFile;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// A reader that normalises line ends for the CSV parser, so that its line count matches the
/// file's: CRLF becomes LF, and a blank line (outside quotes) becomes a line holding one space,
/// which the parser reports as a record (skipped by [`CsvIn::for_each_row`]) instead of silently
/// dropping it.
struct LineNormalizer<R> {
    inner: R,
    buf: Vec<u8>,
    pos: usize,
    cr: bool,
    in_quotes: bool,
    line_start: bool,
}

impl<R> LineNormalizer<R> {
    fn new(inner: R) -> Self {
        LineNormalizer {
            inner,
            buf: Vec::new(),
            pos: 0,
            cr: false,
            in_quotes: false,
            line_start: true,
        }
    }
}

/// Emits one byte (after CR handling) into `out`.
fn emit(b: u8, in_quotes: &mut bool, line_start: &mut bool, out: &mut Vec<u8>) {
    if b == b'"' {
        *in_quotes = !*in_quotes;
    }
    if b == b'\n' {
        if *line_start && !*in_quotes {
            out.push(b' ');
        }
        *line_start = true;
    } else {
        *line_start = false;
    }
    out.push(b);
}

impl<R: BufRead> Read for LineNormalizer<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        while self.pos == self.buf.len() {
            self.buf.clear();
            self.pos = 0;
            let chunk = self.inner.fill_buf()?;
            if chunk.is_empty() {
                if std::mem::take(&mut self.cr) {
                    emit(
                        b'\r',
                        &mut self.in_quotes,
                        &mut self.line_start,
                        &mut self.buf,
                    );
                }
                if self.buf.is_empty() {
                    return Ok(0);
                }
                break;
            }
            // Fast path: a chunk without CR, quotes or blank lines passes through unchanged.
            let special = self.cr
                || chunk.contains(&b'\r')
                || chunk.contains(&b'"')
                || (self.line_start && chunk[0] == b'\n')
                || chunk.windows(2).any(|w| w == b"\n\n");
            let plain = !special;
            if plain {
                self.buf.extend_from_slice(chunk);
                self.line_start = chunk[chunk.len() - 1] == b'\n';
                let n = chunk.len();
                self.inner.consume(n);
                continue;
            }
            for &b in chunk {
                if std::mem::take(&mut self.cr) && b != b'\n' {
                    emit(
                        b'\r',
                        &mut self.in_quotes,
                        &mut self.line_start,
                        &mut self.buf,
                    );
                }
                if b == b'\r' {
                    self.cr = true;
                } else {
                    emit(b, &mut self.in_quotes, &mut self.line_start, &mut self.buf);
                }
            }
            let n = chunk.len();
            self.inner.consume(n);
        }
        let n = out.len().min(self.buf.len() - self.pos);
        out[..n].copy_from_slice(&self.buf[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

/// A column found in the header: its position and the name it goes by.
#[derive(Clone, Debug)]
pub struct Col {
    index: usize,
    name: String,
}

/// A CSV file opened for reading; the header has been read.
pub struct CsvIn {
    file: String,
    headers: Vec<String>,
    reader: csv::Reader<LineNormalizer<BufReader<File>>>,
}

impl CsvIn {
    /// Opens `path` and reads its header; an empty file is an error.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let f = File::open(path).map_err(|e| Error::io(path, e))?;
        let file = path.display().to_string();
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(LineNormalizer::new(BufReader::new(f)));
        let mut rec = csv::StringRecord::new();
        loop {
            let got = reader
                .read_record(&mut rec)
                .map_err(|e| csv_error(&file, e))?;
            if !(got && rec.len() == 1 && rec[0].trim_start_matches('\u{feff}').trim().is_empty()) {
                break;
            }
        }
        if rec
            .iter()
            .all(|h| h.trim_start_matches('\u{feff}').trim().is_empty())
        {
            return Err(Error::invalid(
                &file,
                "line 1",
                "a header row naming the columns, found an empty file",
            ));
        }
        let headers = rec
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let h = if i == 0 {
                    h.trim_start_matches('\u{feff}')
                } else {
                    h
                };
                h.trim().to_string()
            })
            .collect();
        Ok(CsvIn {
            file,
            headers,
            reader,
        })
    }

    /// The file name used in errors.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The header's column names.
    pub fn headers(&self) -> &[String] {
        &self.headers
    }

    fn find(&self, name: &str) -> Result<Option<Col>> {
        let mut hits = self
            .headers
            .iter()
            .enumerate()
            .filter(|(_, h)| h.as_str() == name);
        let first = hits.next();
        if hits.next().is_some() {
            return Err(Error::invalid(
                &self.file,
                format!("column {name}"),
                "a column that appears once in the header, found it twice",
            ));
        }
        Ok(first.map(|(index, _)| Col {
            index,
            name: name.to_string(),
        }))
    }

    /// The first of `names` present in the header, or `None`.
    pub fn opt_col(&self, names: &[&str]) -> Result<Option<Col>> {
        for n in names {
            if let Some(c) = self.find(n)? {
                return Ok(Some(c));
            }
        }
        Ok(None)
    }

    /// The first of `names` present in the header; an error naming the column if none is.
    pub fn col(&self, names: &[&str]) -> Result<Col> {
        self.opt_col(names)?.ok_or_else(|| {
            Error::invalid(
                &self.file,
                format!("column {}", names.join(" or ")),
                format!(
                    "a required column, but the header has only [{}]",
                    self.headers.join(", ")
                ),
            )
        })
    }

    /// Several required columns, one name each.
    pub fn cols<const N: usize>(&self, names: [&str; N]) -> Result<[Col; N]> {
        let v = names
            .iter()
            .map(|n| self.col(&[n]))
            .collect::<Result<Vec<_>>>()?;
        v.try_into()
            .map_err(|_| Error::usage("internal: column count mismatch"))
    }

    /// Calls `f` on every data row, in file order. Rows must have as many fields as the header.
    pub fn for_each_row(&mut self, mut f: impl FnMut(&Row) -> Result<()>) -> Result<()> {
        let mut rec = csv::StringRecord::new();
        loop {
            let got = self
                .reader
                .read_record(&mut rec)
                .map_err(|e| csv_error(&self.file, e))?;
            if !got {
                return Ok(());
            }
            let line = rec.position().map_or(0, |p| p.line());
            if rec.len() == 1 && rec[0].trim().is_empty() && self.headers.len() > 1 {
                continue; // a blank line (in a one-column file it is an empty value)
            }
            if rec.len() != self.headers.len() {
                return Err(Error::invalid(
                    &self.file,
                    format!("line {line}"),
                    format!(
                        "{} fields as in the header, found {} (truncated or malformed row)",
                        self.headers.len(),
                        rec.len()
                    ),
                ));
            }
            f(&Row {
                file: &self.file,
                rec: &rec,
                line,
            })?;
        }
    }
}

/// Maps a `csv` crate error to ours, with the line where it has one.
fn csv_error(file: &str, e: csv::Error) -> Error {
    let line = e.position().map(|p| p.line());
    match e.into_kind() {
        csv::ErrorKind::Io(io) => Error::io(file, io),
        csv::ErrorKind::Utf8 { err, .. } => Error::invalid(
            file,
            format!("line {}", line.unwrap_or(0)),
            format!("UTF-8 text ({err})"),
        ),
        other => Error::invalid(
            file,
            format!("line {}", line.unwrap_or(0)),
            format!("well-formed CSV ({other:?})"),
        ),
    }
}

/// One data row, with typed accessors whose errors name file, line and column.
pub struct Row<'a> {
    file: &'a str,
    rec: &'a csv::StringRecord,
    line: u64,
}

impl Row<'_> {
    /// The 1-based line of the row in the file.
    pub fn line(&self) -> u64 {
        self.line
    }

    /// An error about column `c` of this row.
    pub fn err(&self, c: &Col, expected: impl std::fmt::Display) -> Error {
        Error::invalid(
            self.file,
            format!("line {}, column {}", self.line, c.name),
            expected,
        )
    }

    /// The raw text of column `c`, trimmed (fields are trimmed as they are read, not as a whole
    /// record: most rows are read for a few of their columns).
    pub fn str(&self, c: &Col) -> &str {
        self.rec.get(c.index).unwrap_or("").trim()
    }

    /// A non-empty string.
    pub fn nonempty(&self, c: &Col) -> Result<String> {
        let s = self.str(c);
        if s.is_empty() {
            return Err(self.err(c, "a non-empty value"));
        }
        Ok(s.to_string())
    }

    /// A number that may be empty or NaN (`None` then); other text is an error.
    pub fn opt_f64(&self, c: &Col) -> Result<Option<f64>> {
        let s = self.str(c);
        if s.is_empty() {
            return Ok(None);
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_nan() => Ok(None),
            Ok(v) if v.is_finite() => Ok(Some(v)),
            Ok(_) => Err(self.err(c, format!("a finite number, found {s:?}"))),
            Err(_) => Err(self.err(c, format!("a number, found {s:?}"))),
        }
    }

    /// A finite number.
    pub fn f64(&self, c: &Col) -> Result<f64> {
        self.opt_f64(c)?
            .ok_or_else(|| self.err(c, format!("a finite number, found {:?}", self.str(c))))
    }

    /// Finite numbers from several columns.
    pub fn f64s<const N: usize>(&self, cols: &[Col; N]) -> Result<[f64; N]> {
        let mut out = [0.0; N];
        for (v, c) in out.iter_mut().zip(cols) {
            *v = self.f64(c)?;
        }
        Ok(out)
    }

    /// A quaternion (x, y, z, w) from four columns, normalised; a norm outside [0.5, 2] is an
    /// error (reported at the last column).
    pub fn unit_quaternion(&self, cols: &[Col; 4]) -> Result<[f64; 4]> {
        let q = self.f64s(cols)?;
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(0.5..=2.0).contains(&norm) {
            return Err(self.err(
                &cols[3],
                format!("a unit quaternion (x, y, z, w), found norm {norm}"),
            ));
        }
        Ok(q.map(|v| v / norm))
    }

    /// An integer that may be empty or NaN (`None` then); `"12.0"` is accepted as 12.
    pub fn opt_i64(&self, c: &Col) -> Result<Option<i64>> {
        let s = self.str(c);
        if let Ok(v) = s.parse::<i64>() {
            return Ok(Some(v));
        }
        match self.opt_f64(c) {
            Ok(None) => Ok(None),
            Ok(Some(v)) if v.fract() == 0.0 && v.abs() < 9.0e18 => Ok(Some(v as i64)),
            _ => Err(self.err(c, format!("an integer, found {s:?}"))),
        }
    }

    /// An integer.
    pub fn i64(&self, c: &Col) -> Result<i64> {
        self.opt_i64(c)?
            .ok_or_else(|| self.err(c, format!("an integer, found {:?}", self.str(c))))
    }
}

/// Writes a CSV file atomically: `header`, then `rows` (already formatted fields), LF line ends.
pub fn write_csv<I, R>(path: impl AsRef<Path>, header: &[&str], rows: I) -> Result<()>
where
    I: IntoIterator<Item = R>,
    R: IntoIterator<Item = String>,
{
    let path = path.as_ref();
    let mut f = AtomicFile::create(path)?;
    let err = |e: csv::Error| Error::io(path, std::io::Error::other(e.to_string()));
    {
        let mut w = csv::WriterBuilder::new()
            .terminator(csv::Terminator::Any(b'\n'))
            .from_writer(f.writer());
        w.write_record(header).map_err(err)?;
        for row in rows {
            w.write_record(row).map_err(err)?;
        }
        w.flush().map_err(|e| Error::io(path, e))?;
    }
    f.commit()
}

/// Formats an optional number for CSV: empty when absent.
pub fn fmt_opt(v: Option<f64>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_normalizer_across_buffer_boundaries() {
        let text = b"a,b\r\n\r\n\"x\r\ny\",2\r\rz\r";
        let mut r = LineNormalizer::new(BufReader::with_capacity(1, &text[..]));
        let mut out = vec![];
        let mut byte = [0u8; 1];
        while r.read(&mut byte).unwrap() == 1 {
            out.push(byte[0]);
        }
        assert_eq!(out, b"a,b\n \n\"x\ny\",2\r\rz\r");
    }

    #[test]
    fn header_bom_crlf_quotes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.csv");
        std::fs::write(&p, "\u{feff}b,\"a\"\r\n\"x, y\",2.5\r\n\r\nz,NaN\r\n").unwrap();
        let mut t = CsvIn::open(&p).unwrap();
        let a = t.col(&["a"]).unwrap();
        let b = t.col(&["b"]).unwrap();
        let mut got = vec![];
        t.for_each_row(|r| {
            got.push((r.line(), r.str(&b).to_string(), r.opt_f64(&a)?));
            Ok(())
        })
        .unwrap();
        assert_eq!(
            got,
            vec![
                (2, "x, y".to_string(), Some(2.5)),
                (4, "z".to_string(), None)
            ]
        );
        let e = t.col(&["c"]).unwrap_err().to_string();
        assert!(e.contains("a.csv") && e.contains("column c"), "{e}");
    }
}
