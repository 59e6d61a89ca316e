//! The shared CSV format (`../shared/data/README.md`): header `t,JOINT.x,JOINT.y,JOINT.z,…`
//! plus context columns, numbers only, `.csv` or gzip-compressed `.csv.gz`.

use crate::DataError;
use std::io::Read;
use std::path::Path;

/// A parsed CSV table: header and numeric rows (the `t` column first).
#[derive(Debug, Clone)]
pub struct Table {
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    pub fn column(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }
}

/// Reads a file as text, decompressing `.gz`.
pub fn read_text(path: &Path) -> Result<String, DataError> {
    let io = |source| DataError::Io { path: path.to_path_buf(), source };
    let bytes = std::fs::read(path).map_err(io)?;
    if path.extension().is_some_and(|e| e == "gz") {
        let mut s = String::new();
        flate2::read::GzDecoder::new(&bytes[..]).read_to_string(&mut s).map_err(io)?;
        Ok(s)
    } else {
        String::from_utf8(bytes).map_err(|e| DataError::content(path, format!("not UTF-8 text: {e}")))
    }
}

pub fn read_table(path: &Path) -> Result<Table, DataError> {
    parse_table(&read_text(path)?, path)
}

/// Parses CSV text; `path` is only used to name errors.
pub fn parse_table(text: &str, path: &Path) -> Result<Table, DataError> {
    let mut lines = text.lines().enumerate();
    let (_, header) = lines.next().ok_or_else(|| DataError::content(path, "empty file: no header row"))?;
    let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
    if columns.first().map(String::as_str) != Some("t") {
        return Err(DataError::parse(path, 1, format!("first column must be `t`, found `{}`", columns[0])));
    }
    let mut rows = Vec::new();
    let mut last_t = f64::NEG_INFINITY;
    for (i, line) in lines {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != columns.len() {
            return Err(DataError::parse(
                path,
                line_no,
                format!("{} fields, the header has {}", cells.len(), columns.len()),
            ));
        }
        let mut row = Vec::with_capacity(cells.len());
        for (c, cell) in cells.iter().enumerate() {
            let v: f64 = cell.trim().parse().map_err(|_| {
                DataError::parse(
                    path,
                    line_no,
                    format!("column {} (`{}`): `{cell}` is not a number", c + 1, columns[c]),
                )
            })?;
            if !v.is_finite() {
                return Err(DataError::parse(
                    path,
                    line_no,
                    format!("column {} (`{}`): not finite", c + 1, columns[c]),
                ));
            }
            row.push(v);
        }
        if row[0] <= last_t {
            return Err(DataError::parse(
                path,
                line_no,
                format!("column 1 (`t`): {} does not increase (previous {last_t})", row[0]),
            ));
        }
        last_t = row[0];
        rows.push(row);
    }
    Ok(Table { columns, rows })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_rows_name_file_line_and_column() {
        let p = Path::new("bad.csv");
        let e = parse_table("t,A.x,A.y,A.z\n0,1,2,3\n0.1,1,x,3\n", p).unwrap_err();
        assert_eq!(e.to_string(), "bad.csv:3: column 3 (`A.y`): `x` is not a number");
        let e = parse_table("t,A.x,A.y,A.z\n0,1,2,3\n0.1,1,2\n", p).unwrap_err();
        assert_eq!(e.to_string(), "bad.csv:3: 3 fields, the header has 4");
        let e = parse_table("t,A.x\n0.1,1\n0.1,2\n", p).unwrap_err();
        assert!(e.to_string().starts_with("bad.csv:3: column 1 (`t`)"), "{e}");
        let e = parse_table("", p).unwrap_err();
        assert!(e.to_string().contains("empty"));
    }
}
