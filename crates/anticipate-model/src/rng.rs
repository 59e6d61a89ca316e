//! A small seeded generator (SplitMix64; normals by Box–Muller, or by the ziggurat where
//! inference draws thousands per frame): deterministic shuffles and samples without a
//! dependency.

#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ GOLDEN, spare: None }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = self.uniform().max(f64::MIN_POSITIVE);
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }

    /// A standard normal by the ziggurat (Marsaglia & Tsang 2000, 128 layers): almost always
    /// one 64-bit draw, a table lookup and a multiply. Inference draws ~8000 a forecast, where
    /// Box–Muller's log and sincos were a tenth of the sampled futures' time. The layer comes
    /// from the low bits and the value from the high 32, so the two are independent.
    pub fn normal_f32(&mut self) -> f32 {
        self.normal_f32_from(ziggurat())
    }

    /// `v[i] += sd[i] · z` for each i, z drawn by [`Rng::normal_f32`] in order: the same
    /// values as a loop of single draws, the table looked up once (a Gaussian around `v`).
    pub fn add_normals_f32(&mut self, sd: &[f32], v: &mut [f32]) {
        let t = ziggurat();
        for (o, s) in v.iter_mut().zip(sd) {
            *o += s * self.normal_f32_from(t);
        }
    }

    #[inline(always)]
    fn normal_f32_from(&mut self, t: &Ziggurat) -> f32 {
        loop {
            let u = self.next_u64();
            let hz = (u >> 32) as u32 as i32;
            let iz = (u & 127) as usize;
            let x = hz as f64 * t.w[iz];
            if (hz.unsigned_abs() as f64) < t.k[iz] {
                return x as f32;
            }
            if let Some(x) = self.normal_slow(t, hz, iz, x) {
                return x;
            }
        }
    }

    /// The ziggurat's rare branch (about 1 % of draws): the tail, or a wedge's rejection test.
    #[cold]
    #[inline(never)]
    fn normal_slow(&mut self, t: &Ziggurat, hz: i32, iz: usize, x: f64) -> Option<f32> {
        if iz == 0 {
            // The tail beyond R, by Marsaglia's exponential method.
            loop {
                let a = -(self.uniform().max(f64::MIN_POSITIVE)).ln() / ZIG_R;
                let b = -(self.uniform().max(f64::MIN_POSITIVE)).ln();
                if b + b >= a * a {
                    return Some((if hz > 0 { ZIG_R + a } else { -ZIG_R - a }) as f32);
                }
            }
        }
        (t.f[iz] + self.uniform() * (t.f[iz - 1] - t.f[iz]) < (-0.5 * x * x).exp()).then_some(x as f32)
    }

    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = (self.next_u64() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }
}

/// SplitMix64's increment (γ).
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// The ziggurat's right edge and layer area for 128 layers (Marsaglia & Tsang 2000).
const ZIG_R: f64 = 3.442_619_855_899;
const ZIG_V: f64 = 9.912_563_035_262_17e-3;

struct Ziggurat {
    /// Accept |hz| below this at once (scaled to 2³¹).
    k: [f64; 128],
    /// hz → x.
    w: [f64; 128],
    /// The density at each layer's edge.
    f: [f64; 128],
}

fn ziggurat() -> &'static Ziggurat {
    static T: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let m1 = 2_147_483_648.0;
        let (mut d, mut t) = (ZIG_R, ZIG_R);
        let q = ZIG_V / (-0.5 * d * d).exp();
        let mut z = Ziggurat { k: [0.0; 128], w: [0.0; 128], f: [0.0; 128] };
        z.k[0] = (d / q) * m1;
        z.k[1] = 0.0;
        z.w[0] = q / m1;
        z.w[127] = d / m1;
        z.f[0] = 1.0;
        z.f[127] = (-0.5 * d * d).exp();
        for i in (1..=126).rev() {
            d = (-2.0 * (ZIG_V / d + (-0.5 * d * d).exp()).ln()).sqrt();
            z.k[i + 1] = (d / t) * m1;
            t = d;
            z.f[i] = (-0.5 * d * d).exp();
            z.w[i] = d / m1;
        }
        z
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_has_unit_moments_and_is_seeded() {
        let mut r = Rng::new(7);
        let xs: Vec<f64> = (0..20000).map(|_| r.normal()).collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64;
        assert!(m.abs() < 0.03 && (v - 1.0).abs() < 0.05, "{m} {v}");
        assert_eq!(Rng::new(3).next_u64(), Rng::new(3).next_u64());
    }

    #[test]
    fn the_ziggurat_draws_a_standard_normal() {
        let mut r = Rng::new(11);
        let n = 400_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal_f32() as f64).collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
        let kurt = xs.iter().map(|x| (x - m).powi(4)).sum::<f64>() / n as f64 / (v * v);
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01 && (kurt - 3.0).abs() < 0.05, "{m} {v} {kurt}");
        // The mass beyond 1, 2, 3 and 3.44 (the tail past the base layer) as a Gaussian's.
        for (edge, want) in [(1.0, 0.317_311), (2.0, 0.045_500), (3.0, 0.002_700), (ZIG_R, 0.000_576)] {
            let got = xs.iter().filter(|x| x.abs() > edge).count() as f64 / n as f64;
            let se = (want * (1.0 - want) / n as f64).sqrt();
            assert!((got - want).abs() < 5.0 * se, "P(|x| > {edge}) = {got}, want {want}");
        }
        let mut a = Rng::new(5);
        let mut b = Rng::new(5);
        assert!((0..100).all(|_| a.normal_f32() == b.normal_f32()));
    }

    /// The bulk fill is single draws in order (tails and wedges included: 20 000 draws take
    /// the rare branch ~200 times), and leaves the generator where they would.
    #[test]
    fn a_bulk_fill_is_single_draws_in_order() {
        let n = 20_000;
        let mean: Vec<f32> = (0..n).map(|i| (i % 7) as f32 - 3.0).collect();
        let sd: Vec<f32> = (0..n).map(|i| 0.5 + (i % 5) as f32).collect();
        let (mut a, mut b) = (Rng::new(21), Rng::new(21));
        let mut bulk = mean.clone();
        a.add_normals_f32(&sd, &mut bulk);
        for i in 0..n {
            assert_eq!(bulk[i].to_bits(), (mean[i] + sd[i] * b.normal_f32()).to_bits(), "draw {i}");
        }
        assert_eq!(a.next_u64(), b.next_u64());
    }
}
