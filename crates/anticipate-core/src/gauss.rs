//! Small Gaussian helpers (no libm dependency).

/// erf with absolute error below 1.2e-7 (Numerical Recipes' erfc Chebyshev fit).
pub fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
}

/// Standard normal CDF.
pub fn phi(x: f64) -> f64 {
    0.5 * (1.0 + erf(x / std::f64::consts::SQRT_2))
}

/// Probability that a normal variable N(mean, var) lies in [lo, hi].
pub fn interval_probability(mean: f64, var: f64, lo: f64, hi: f64) -> f64 {
    if var <= 0.0 {
        return if (lo..=hi).contains(&mean) { 1.0 } else { 0.0 };
    }
    let s = var.sqrt();
    (phi((hi - mean) / s) - phi((lo - mean) / s)).clamp(0.0, 1.0)
}

/// log N(x | mean, var · I) for 3-vectors with isotropic variance per axis given per axis.
pub fn log_normal_diag(x: &[f64; 3], mean: &[f64; 3], var: &[f64; 3]) -> f64 {
    let mut acc = 0.0;
    for k in 0..3 {
        let v = var[k].max(1e-12);
        let d = x[k] - mean[k];
        acc += -0.5 * ((2.0 * std::f64::consts::PI).ln() + v.ln() + d * d / v);
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_known_values() {
        assert!((erf(0.0)).abs() < 1e-7);
        assert!((erf(1.0) - 0.842_700_79).abs() < 2e-7);
        assert!((erf(-2.0) + 0.995_322_27).abs() < 2e-7);
        assert!((phi(1.959_964) - 0.975).abs() < 1e-6);
    }
}
