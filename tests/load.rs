//! `anticipate bench --load`: the multi-process layout on loopback (a router and every stage as
//! its own process) with two people replayed, measured from the bench's own subscriber.

mod common;

use common::*;
use std::process::Command;

/// The table's row for 2 people: its cells, and the whole row for failure messages.
struct Row {
    cells: Vec<String>,
    text: String,
}

impl Row {
    fn num(&self, i: usize) -> f64 {
        self.cells[i].parse().unwrap_or_else(|_| panic!("cell {i} `{}` of {}", self.cells[i], self.text))
    }
}

/// Runs `bench --load 2 --warmup 3 --duration 4` with `extra` on the lab layout over two unseen
/// people; the Markdown table, and its row for 2 people.
fn load_two_people(name: &str, extra: &[&str]) -> (String, Row) {
    let scratch = Scratch::new(name);
    let data = write_unseen_folder(&scratch);
    let table = scratch.path("load.md");
    let lab = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/lab.toml");
    let out = Command::new(BIN)
        .args(["bench", "--load", "2", "--warmup", "3", "--duration", "4"])
        .args(extra)
        .arg("--config")
        .arg(&lab)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&table)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    let md = std::fs::read_to_string(&table).unwrap();
    let row = md.lines().find(|l| l.starts_with("| 2 |")).unwrap_or_else(|| panic!("no row for 2 people:\n{md}"));
    let cells: Vec<String> = row.split('|').map(str::trim).filter(|c| !c.is_empty()).map(String::from).collect();
    let text = cells.join(" | ");
    (md, Row { cells, text })
}

#[test]
fn the_load_bench_measures_every_person_through_the_layout() {
    let (md, r) = load_two_people("load", &["--hops"]);
    let (cells, row, num) = (&r.cells, &r.text, |i| r.num(i));
    assert_eq!(num(1), 2.0, "both people seen: {row}");
    // The take is 15 s long at 30 Hz: after the warm-up every frame has a full window.
    assert!(num(2) > 20.0, "skeletons per body per second: {row}");
    assert!(num(3) > 20.0 && num(4) > 0.8, "intents per body per second, and per skeleton: {row}");
    let (p50, p99) = (num(5), num(6));
    assert!(p50 > 0.0 && p50 <= p99 && p99 < 500.0, "capture → intent latency: {row}");
    // The hops are measured and ordered: pose before forecast before intent.
    let hop = |i: usize| -> f64 { cells[i].split('/').next().unwrap().trim().parse().unwrap() };
    assert!(hop(8) > 0.0 && hop(8) <= hop(9) && hop(9) <= p50 + 5.0, "hops: {row}");
    assert_eq!(cells[10], "0", "stale inputs: {row}");
    assert_eq!(cells[13], "0", "refused: {row}");
    // A count, then by stage where any: "3 (predict 3)".
    assert!(cells[12].split(' ').next().is_some_and(|n| n.parse::<u64>().is_ok()), "superseded: {row}");
    // Every process of the layout was measured.
    for stage in ["router", "capture", "normalise", "predict", "intent", "occupancy", "safety"] {
        assert!(md.contains(&format!("CPU {stage} (%)")), "no CPU column for {stage}:\n{md}");
    }
}

/// `--colocated`: every stage but capture in one `up` process; the same people reach the same
/// intents, and the table names that one process.
#[test]
fn the_colocated_layout_serves_every_person_from_one_process() {
    let (md, r) = load_two_people("load-colocated", &["--colocated"]);
    let (cells, row, num) = (&r.cells, &r.text, |i| r.num(i));
    assert_eq!(num(1), 2.0, "both people seen: {row}");
    assert!(num(3) > 20.0 && num(4) > 0.8, "intents per body per second, and per skeleton: {row}");
    assert_eq!(cells[10], "0", "stale inputs: {row}");
    for proc in ["router", "capture", "stages"] {
        assert!(md.contains(&format!("CPU {proc} (%)")), "no CPU column for {proc}:\n{md}");
    }
    assert!(!md.contains("CPU predict (%)"), "predict ran as a process of its own:\n{md}");
}

/// `--voxels 1`: the layout gains the voxels stage, a grid at every forecast, measured like
/// every other process; the people stand in its grid.
#[test]
fn the_load_bench_adds_the_voxels_stage() {
    let (md, r) = load_two_people("load-voxels", &["--voxels", "1"]);
    let (cells, row, num) = (&r.cells, &r.text, |i| r.num(i));
    assert!(md.contains("with the voxels stage, a grid every 1 forecasts"), "{md}");
    assert_eq!(num(1), 2.0, "both people seen: {row}");
    assert!(num(3) > 20.0, "intents per body per second: {row}");
    assert_eq!(cells[10], "0", "stale inputs: {row}");
    let columns: Vec<&str> = md.lines().nth(2).unwrap().split('|').map(str::trim).collect();
    let at = columns.iter().position(|c| *c == "CPU voxels (%)").unwrap_or_else(|| panic!("no voxels column:\n{md}"));
    let cpu: f64 = row.split('|').map(str::trim).nth(at - 1).unwrap().parse().unwrap();
    // Two people's grids at 30 Hz are work: the stage ran and marked something.
    assert!(cpu >= 1.0, "voxels process CPU {cpu} %: {row}");
}

/// `--hop-latency`: both paths, both gaps, percentiles in order.
#[test]
fn the_hop_bench_times_both_paths() {
    let out = Command::new(BIN).args(["bench", "--hop-latency", "--iterations", "20"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<Vec<&str>> = text
        .lines()
        .filter(|l| l.starts_with("| client") || l.starts_with("| peer"))
        .map(|l| l.split('|').map(str::trim).filter(|c| !c.is_empty()).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{text}");
    for r in &rows {
        let q: Vec<f64> = r[2..5].iter().map(|c| c.parse().unwrap()).collect();
        assert!(q[0] > 0.0 && q[0] <= q[1] && q[1] <= q[2] && q[2] < 1e6, "{r:?}");
    }
}
