//! The learned latent space (paper Sec. IV-E): one limb's encoder mean μ₁ for every window,
//! projected onto its first two principal components, coloured by a label.

use crate::plot::{scatter, PlotError};
use std::io::Write;
use std::path::Path;

/// Principal axes of row vectors by power iteration with deflation (the codes are 20-D).
pub fn pca2(rows: &[Vec<f32>]) -> (Vec<f64>, [Vec<f64>; 2]) {
    let d = rows.first().map_or(0, |r| r.len());
    let n = rows.len().max(1) as f64;
    let mean: Vec<f64> = (0..d).map(|k| rows.iter().map(|r| r[k] as f64).sum::<f64>() / n).collect();
    let mut cov = vec![vec![0.0; d]; d];
    for r in rows {
        for a in 0..d {
            for b in 0..d {
                cov[a][b] += (r[a] as f64 - mean[a]) * (r[b] as f64 - mean[b]) / n;
            }
        }
    }
    let mut axes: [Vec<f64>; 2] = [vec![0.0; d], vec![0.0; d]];
    for axis in axes.iter_mut() {
        let mut v: Vec<f64> = (0..d).map(|k| 1.0 + k as f64 * 0.01).collect();
        let mut lambda = 0.0;
        for _ in 0..500 {
            let w: Vec<f64> = (0..d).map(|a| (0..d).map(|b| cov[a][b] * v[b]).sum()).collect();
            lambda = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if lambda == 0.0 {
                break;
            }
            v = w.iter().map(|x| x / lambda).collect();
        }
        for a in 0..d {
            for b in 0..d {
                cov[a][b] -= lambda * v[a] * v[b];
            }
        }
        *axis = v;
    }
    (mean, axes)
}

pub fn project(r: &[f32], mean: &[f64], axes: &[Vec<f64>; 2]) -> (f64, f64) {
    let c = |ax: &Vec<f64>| r.iter().zip(mean).zip(ax).map(|((x, m), a)| (*x as f64 - m) * a).sum::<f64>();
    (c(&axes[0]), c(&axes[1]))
}

pub struct Point {
    pub label: String,
    pub sequence: String,
    pub frame: usize,
    pub pc: (f64, f64),
}

pub fn write_csv(points: &[Point], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "label,sequence,frame,pc1,pc2")?;
    for p in points {
        writeln!(f, "{},{},{},{:.5},{:.5}", p.label, p.sequence, p.frame, p.pc.0, p.pc.1)?;
    }
    f.flush()
}

pub fn plot(points: &[Point], stem: &Path, title: &str) -> Result<(), PlotError> {
    let mut labels: Vec<String> = points.iter().map(|p| p.label.clone()).collect();
    labels.sort();
    labels.dedup();
    let groups: Vec<(String, Vec<(f64, f64)>)> =
        labels.iter().map(|l| (l.clone(), points.iter().filter(|p| &p.label == l).map(|p| p.pc).collect())).collect();
    scatter(stem, title, "principal component 1", "principal component 2", &groups)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_finds_the_dominant_direction() {
        let rows: Vec<Vec<f32>> = (0..200)
            .map(|i| {
                let t = i as f32 / 10.0 - 10.0;
                vec![t, 0.5 * t + 0.01 * (i % 3) as f32, 0.02 * (i % 5) as f32]
            })
            .collect();
        let (_, axes) = pca2(&rows);
        let a = &axes[0];
        let cos = (a[0] * 1.0 + a[1] * 0.5) / (1.25f64.sqrt() * a.iter().map(|x| x * x).sum::<f64>().sqrt());
        assert!(cos.abs() > 0.999, "{a:?}");
    }
}
