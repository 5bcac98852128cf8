//! JSON reading with errors that name the file and the JSON path of the bad value, shared by the
//! JSON readers.
//!
//! Python's `json.dump` writes `NaN`, `Infinity` and `-Infinity`, which are not JSON; they are read
//! as `null` so that a reader can treat them as missing values (or report them by path) instead of
//! failing with a parse error.

use crate::error::{Error, Result};
use crate::io::atomic::write_string;
use serde_json::{Map, Value};
use std::path::Path;

/// Reads and parses a JSON file.
pub fn read_json(path: impl AsRef<Path>) -> Result<Value> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_json(&text, &path.display().to_string())
}

/// Parses JSON text; `file` names the source in errors.
pub fn parse_json(text: &str, file: &str) -> Result<Value> {
    let text = text.trim_start_matches('\u{feff}');
    let cleaned;
    let text = if text.contains("NaN") || text.contains("Infinity") {
        cleaned = non_finite_to_null(text);
        cleaned.as_str()
    } else {
        text
    };
    serde_json::from_str(text).map_err(|e| {
        Error::invalid(
            file,
            format!("line {}, column {}", e.line(), e.column()),
            format!("valid JSON ({e})"),
        )
    })
}

/// Replaces the bare tokens `NaN`, `Infinity` and `-Infinity` outside strings with `null`.
fn non_finite_to_null(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let (mut in_str, mut escaped) = (false, false);
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_str {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_str = false;
            }
        } else if c == '"' {
            in_str = true;
        } else {
            let token = ["-Infinity", "Infinity", "NaN"]
                .into_iter()
                .find(|t| rest.starts_with(t));
            if let Some(t) = token {
                out.push_str("null");
                rest = &rest[t.len()..];
                continue;
            }
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    out
}

/// Writes a JSON value atomically (compact if `pretty` is false).
pub fn write_json(path: impl AsRef<Path>, v: &Value, pretty: bool) -> Result<()> {
    let path = path.as_ref();
    let text = if pretty {
        serde_json::to_string_pretty(v)
    } else {
        serde_json::to_string(v)
    }
    .map_err(|e| Error::io(path, std::io::Error::other(e)))?;
    write_string(path, &(text + "\n"))
}

static NULL: Value = Value::Null;

/// A JSON value being read, with the file and the path that leads to it.
#[derive(Clone, Copy)]
pub struct At<'a> {
    file: &'a str,
    parent: Option<&'a PathPart<'a>>,
    v: &'a Value,
}

/// One step of a JSON path (kept as a linked list on the stack; formatted only on error).
pub struct PathPart<'a> {
    parent: Option<&'a PathPart<'a>>,
    step: Step<'a>,
}

enum Step<'a> {
    Key(&'a str),
    Index(usize),
}

fn fmt_path(p: Option<&PathPart>) -> String {
    let mut steps = vec![];
    let mut cur = p;
    while let Some(part) = cur {
        steps.push(&part.step);
        cur = part.parent;
    }
    let mut s = String::new();
    for step in steps.into_iter().rev() {
        match step {
            Step::Key(k) => {
                let plain = !k.is_empty()
                    && k.chars()
                        .all(|c| c.is_ascii_alphanumeric() || "_-".contains(c));
                if plain {
                    if !s.is_empty() {
                        s.push('.');
                    }
                    s.push_str(k);
                } else {
                    s.push_str(&format!("[{k:?}]"));
                }
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    if s.is_empty() {
        "(top level)".to_string()
    } else {
        s
    }
}

/// A short description of a value for error messages.
pub fn describe(v: &Value) -> String {
    let s = match v {
        Value::Null => "null (or NaN)".to_string(),
        Value::Bool(b) => format!("boolean {b}"),
        Value::Number(n) => format!("number {n}"),
        Value::String(s) => format!("string {s:?}"),
        Value::Array(a) => format!("an array of {} items", a.len()),
        Value::Object(o) => format!("an object with {} keys", o.len()),
    };
    if s.chars().count() > 80 {
        format!("{}...", s.chars().take(77).collect::<String>())
    } else {
        s
    }
}

impl<'a> At<'a> {
    /// The top-level value of `file`.
    pub fn root(file: &'a str, v: &'a Value) -> Self {
        At {
            file,
            parent: None,
            v,
        }
    }

    /// The value itself.
    pub fn value(&self) -> &'a Value {
        self.v
    }

    /// The JSON path of this value, for messages.
    pub fn path(&self) -> String {
        fmt_path(self.parent)
    }

    /// An error about this value.
    pub fn err(&self, expected: impl std::fmt::Display) -> Error {
        Error::invalid(self.file, self.path(), expected)
    }

    /// An error about this value: `what` was expected, describing what was found.
    pub fn wrong(&self, what: &str) -> Error {
        self.err(format!("{what}, found {}", describe(self.v)))
    }

    /// Calls `f` with the child at `step` (the path is built on the stack).
    fn child<R>(&self, step: Step<'_>, v: &Value, f: impl FnOnce(At<'_>) -> R) -> R {
        let part = PathPart {
            parent: self.parent,
            step,
        };
        f(At {
            file: self.file,
            parent: Some(&part),
            v,
        })
    }

    /// The object's map.
    pub fn obj(&self) -> Result<&'a Map<String, Value>> {
        self.v.as_object().ok_or_else(|| self.wrong("an object"))
    }

    /// The array's items.
    pub fn arr(&self) -> Result<&'a [Value]> {
        self.v
            .as_array()
            .map(Vec::as_slice)
            .ok_or_else(|| self.wrong("an array"))
    }

    /// Applies `f` to member `key`, which must exist.
    pub fn key<R>(&self, key: &str, f: impl FnOnce(At<'_>) -> Result<R>) -> Result<R> {
        let m = self.obj()?;
        match m.get(key) {
            Some(v) => self.child(Step::Key(key), v, f),
            None => self.child(Step::Key(key), &NULL, |a| {
                Err(a.err("a required key, but it is missing"))
            }),
        }
    }

    /// Applies `f` to member `key` if it exists and is not `null`.
    pub fn opt<R>(&self, key: &str, f: impl FnOnce(At<'_>) -> Result<R>) -> Result<Option<R>> {
        match self.obj()?.get(key) {
            Some(Value::Null) | None => Ok(None),
            Some(v) => self.child(Step::Key(key), v, f).map(Some),
        }
    }

    /// Applies `f` to every member of the object, in file order.
    pub fn each_entry(&self, mut f: impl FnMut(&str, At<'_>) -> Result<()>) -> Result<()> {
        for (k, v) in self.obj()? {
            self.child(Step::Key(k), v, |a| f(k, a))?;
        }
        Ok(())
    }

    /// Applies `f` to every item of the array.
    pub fn each_item(&self, mut f: impl FnMut(usize, At<'_>) -> Result<()>) -> Result<()> {
        for (i, v) in self.arr()?.iter().enumerate() {
            self.child(Step::Index(i), v, |a| f(i, a))?;
        }
        Ok(())
    }

    /// Applies `f` to item `i` of the array, which must exist.
    pub fn item<R>(&self, i: usize, f: impl FnOnce(At<'_>) -> Result<R>) -> Result<R> {
        let a = self.arr()?;
        match a.get(i) {
            Some(v) => self.child(Step::Index(i), v, f),
            None => Err(self.err(format!(
                "an array with an item {i}, found {} items",
                a.len()
            ))),
        }
    }

    /// A number; `null` (also `NaN` in the file) reads as NaN, infinities are rejected as null.
    pub fn f64_or_nan(&self) -> Result<f64> {
        match self.v {
            Value::Null => Ok(f64::NAN),
            Value::Number(n) => n.as_f64().ok_or_else(|| self.wrong("a number")),
            _ => Err(self.wrong("a number")),
        }
    }

    /// A finite number.
    pub fn f64(&self) -> Result<f64> {
        let x = self.f64_or_nan()?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.wrong("a finite number"))
        }
    }

    /// A non-negative integer (an integral float such as `3.0` is accepted).
    pub fn usize(&self) -> Result<usize> {
        if let Some(n) = self.v.as_u64() {
            return usize::try_from(n).map_err(|_| self.wrong("a small non-negative integer"));
        }
        match self.v.as_f64() {
            Some(x) if x >= 0.0 && x.fract() == 0.0 && x < 1e15 => Ok(x as usize),
            _ => Err(self.wrong("a non-negative integer")),
        }
    }

    /// An integer (an integral float is accepted).
    pub fn i64(&self) -> Result<i64> {
        if let Some(n) = self.v.as_i64() {
            return Ok(n);
        }
        match self.v.as_f64() {
            Some(x) if x.fract() == 0.0 && x.abs() < 9e18 => Ok(x as i64),
            _ => Err(self.wrong("an integer")),
        }
    }

    /// A string.
    pub fn str(&self) -> Result<&'a str> {
        self.v.as_str().ok_or_else(|| self.wrong("a string"))
    }

    /// A boolean (`0`/`1` accepted).
    pub fn bool(&self) -> Result<bool> {
        match self.v {
            Value::Bool(b) => Ok(*b),
            Value::Number(n) if n.as_f64() == Some(0.0) => Ok(false),
            Value::Number(n) if n.as_f64() == Some(1.0) => Ok(true),
            _ => Err(self.wrong("a boolean")),
        }
    }

    /// An array of finite numbers.
    pub fn f64s(&self) -> Result<Vec<f64>> {
        let mut out = Vec::with_capacity(self.arr()?.len());
        self.each_item(|_, a| {
            out.push(a.f64()?);
            Ok(())
        })?;
        Ok(out)
    }

    /// A matrix of `rows` rows of `cols` finite numbers, row-major.
    pub fn matrix(&self, rows: usize, cols: usize) -> Result<Vec<f64>> {
        let a = self.arr()?;
        if a.len() != rows {
            return Err(self.wrong(&format!("a {rows}x{cols} matrix ({rows} rows)")));
        }
        let mut out = Vec::with_capacity(rows * cols);
        self.each_item(|_, row| {
            let r = row.f64s()?;
            if r.len() != cols {
                return Err(row.wrong(&format!("a matrix row of {cols} numbers")));
            }
            out.extend(r);
            Ok(())
        })?;
        Ok(out)
    }

    /// Deserialises this value with serde; a failure is reported at this path.
    pub fn de<T: serde::de::DeserializeOwned>(&self) -> Result<T> {
        T::deserialize(self.v).map_err(|e| self.err(e.to_string()))
    }
}

/// Formats a frame number map key: `12`.
pub fn frame_key(frame: usize) -> String {
    frame.to_string()
}

/// Parses a frame-number key (`"12"`, also `"000012"`); an error at `at` otherwise.
pub fn parse_frame_key(key: &str, at: &At) -> Result<usize> {
    if key.is_empty() || !key.bytes().all(|b| b.is_ascii_digit()) {
        return Err(at.err(format!(
            "a key that is a frame number (digits), found {key:?}"
        )));
    }
    key.parse::<usize>()
        .map_err(|_| at.err(format!("a frame number that fits in memory, found {key:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_tokens_become_null_outside_strings() {
        let v = parse_json(
            r#"{"a": [NaN, -Infinity, 1], "NaN": "x NaN \" Infinity"}"#,
            "f",
        )
        .unwrap();
        assert_eq!(v["a"], serde_json::json!([null, null, 1]));
        assert_eq!(v["NaN"], "x NaN \" Infinity");
    }

    #[test]
    fn errors_name_the_path() {
        let v = parse_json(r#"{"cam 1": {"k": [[1, 2], [3, "x"]]}}"#, "f.json").unwrap();
        let e = At::root("f.json", &v)
            .key("cam 1", |c| c.key("k", |k| k.matrix(2, 2)))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.json: [\"cam 1\"].k[1][1]:"), "{e}");
        let e = parse_json("{\"a\": ", "g.json").unwrap_err().to_string();
        assert!(e.contains("g.json") && e.contains("line 1"), "{e}");
    }
}
