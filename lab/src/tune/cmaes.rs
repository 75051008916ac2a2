//! A compact (μ/μ_w, λ)-CMA-ES (Hansen, "The CMA Evolution Strategy: A Tutorial", 2016,
//! and his `purecma` reference), ask/tell, with its own seeded generator so that a search
//! is reproducible from its seed alone (`tune --resume` replays on that).
//!
//! Hand-written rather than the `cmaes` crate: that crate (0.2.2, 5 releases, ~70
//! downloads a month) pulls its own nalgebra and plotters versions (a second copy of
//! each to build on shared cores) and drives the objective itself, while `tune` needs
//! ask/tell to evaluate a generation on its own threads and to replay a log.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, seedable, good enough for sampling.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller; one of the pair is dropped: simplicity over speed).
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The strategy's state.
#[derive(Debug, Clone)]
pub struct CmaEs {
    n: usize,
    lambda: usize,
    weights: Vec<f64>,
    mueff: f64,
    cc: f64,
    cs: f64,
    c1: f64,
    cmu: f64,
    damps: f64,
    chi_n: f64,
    mean: DVector<f64>,
    sigma: f64,
    pc: DVector<f64>,
    ps: DVector<f64>,
    c: DMatrix<f64>,
    b: DMatrix<f64>,
    d: DVector<f64>,
    inv_sqrt_c: DMatrix<f64>,
    generations: usize,
    rng: Rng,
    /// The generation last handed out by [`CmaEs::ask`].
    pending: Vec<DVector<f64>>,
}

impl CmaEs {
    /// Start at `mean` with step size `sigma`, the default population
    /// λ = 4 + ⌊3 ln n⌋ and the default (Hansen's) learning rates.
    pub fn new(mean: &[f64], sigma: f64, seed: u64) -> Result<Self, String> {
        let n = mean.len();
        if n == 0 {
            return Err("CMA-ES needs at least one dimension".into());
        }
        if !(sigma > 0.0 && sigma.is_finite()) || mean.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "CMA-ES needs a finite start and a positive step, got σ = {sigma}"
            ));
        }
        let nf = n as f64;
        let lambda = 4 + (3.0 * nf.ln()).floor() as usize;
        let mu = lambda / 2;
        let raw: Vec<f64> = (0..mu)
            .map(|i| (mu as f64 + 0.5).ln() - ((i + 1) as f64).ln())
            .collect();
        let sum: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / sum).collect();
        let mueff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let cc = (4.0 + mueff / nf) / (nf + 4.0 + 2.0 * mueff / nf);
        let cs = (mueff + 2.0) / (nf + mueff + 5.0);
        let c1 = 2.0 / ((nf + 1.3).powi(2) + mueff);
        let cmu = (1.0 - c1).min(2.0 * (mueff - 2.0 + 1.0 / mueff) / ((nf + 2.0).powi(2) + mueff));
        let damps = 1.0 + 2.0 * (((mueff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Ok(CmaEs {
            n,
            lambda,
            weights,
            mueff,
            cc,
            cs,
            c1,
            cmu,
            damps,
            chi_n,
            mean: DVector::from_column_slice(mean),
            sigma,
            pc: DVector::zeros(n),
            ps: DVector::zeros(n),
            c: DMatrix::identity(n, n),
            b: DMatrix::identity(n, n),
            d: DVector::from_element(n, 1.0),
            inv_sqrt_c: DMatrix::identity(n, n),
            generations: 0,
            rng: Rng::new(seed),
            pending: Vec::new(),
        })
    }

    pub fn population_size(&self) -> usize {
        self.lambda
    }
    pub fn mean(&self) -> Vec<f64> {
        self.mean.iter().copied().collect()
    }
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// The next generation's λ candidates.
    pub fn ask(&mut self) -> Vec<Vec<f64>> {
        let mut out = Vec::with_capacity(self.lambda);
        self.pending.clear();
        for _ in 0..self.lambda {
            let z = DVector::from_fn(self.n, |i, _| self.d[i] * self.rng.normal());
            let x = &self.mean + (&self.b * z) * self.sigma;
            out.push(x.iter().copied().collect());
            self.pending.push(x);
        }
        out
    }

    /// The values of the candidates of the last [`CmaEs::ask`], in that order (lower is
    /// better); the strategy adapts its mean, step and covariance.
    pub fn tell(&mut self, values: &[f64]) -> Result<(), String> {
        if values.len() != self.pending.len() || self.pending.is_empty() {
            return Err(format!(
                "CMA-ES: {} values for {} candidates",
                values.len(),
                self.pending.len()
            ));
        }
        let mut order: Vec<usize> = (0..values.len()).collect();
        // NaN ranks last.
        order.sort_by(|&a, &b| {
            let (fa, fb) = (values[a], values[b]);
            fa.partial_cmp(&fb)
                .unwrap_or_else(|| fa.is_nan().cmp(&fb.is_nan()))
        });
        self.generations += 1;
        let old = self.mean.clone();
        let mut mean = DVector::zeros(self.n);
        for (w, &i) in self.weights.iter().zip(&order) {
            mean += &self.pending[i] * *w;
        }
        self.mean = mean;
        let y_w = (&self.mean - &old) / self.sigma;
        self.ps = &self.ps * (1.0 - self.cs)
            + (&self.inv_sqrt_c * &y_w) * (self.cs * (2.0 - self.cs) * self.mueff).sqrt();
        let evaluations = (self.generations * self.lambda) as f64;
        let ps_norm = self.ps.norm();
        let hsig = ps_norm
            / (1.0 - (1.0 - self.cs).powf(2.0 * evaluations / self.lambda as f64)).sqrt()
            / self.chi_n
            < 1.4 + 2.0 / (self.n as f64 + 1.0);
        let h = if hsig { 1.0 } else { 0.0 };
        self.pc = &self.pc * (1.0 - self.cc)
            + &y_w * (h * (self.cc * (2.0 - self.cc) * self.mueff).sqrt());
        let mut rank_mu = DMatrix::zeros(self.n, self.n);
        for (w, &i) in self.weights.iter().zip(&order) {
            let a = (&self.pending[i] - &old) / self.sigma;
            rank_mu += (&a * a.transpose()) * *w;
        }
        let rank_one = &self.pc * self.pc.transpose();
        self.c = &self.c * (1.0 - self.c1 - self.cmu)
            + (rank_one + &self.c * ((1.0 - h) * self.cc * (2.0 - self.cc))) * self.c1
            + rank_mu * self.cmu;
        self.sigma *= ((self.cs / self.damps) * (ps_norm / self.chi_n - 1.0)).exp();
        self.decompose();
        self.pending.clear();
        Ok(())
    }

    /// B, D and C^-1/2 from C (n is small: every generation).
    fn decompose(&mut self) {
        let sym = (&self.c + self.c.transpose()) * 0.5;
        let eig = SymmetricEigen::new(sym.clone());
        if eig.eigenvalues.iter().all(|v| v.is_finite()) {
            self.c = sym;
            self.b = eig.eigenvectors;
            self.d = eig.eigenvalues.map(|v| v.max(1e-300).sqrt());
            let inv = DMatrix::from_diagonal(&self.d.map(|v| 1.0 / v));
            self.inv_sqrt_c = &self.b * inv * self.b.transpose();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Minimise `f` for at most `budget` evaluations; the best value and point.
    fn minimise(
        f: impl Fn(&[f64]) -> f64,
        start: &[f64],
        sigma: f64,
        budget: usize,
    ) -> (f64, Vec<f64>) {
        let mut es = CmaEs::new(start, sigma, 7).expect("valid");
        let mut best = (f64::INFINITY, start.to_vec());
        let mut used = 0;
        while used + es.population_size() <= budget {
            let xs = es.ask();
            let fs: Vec<f64> = xs.iter().map(|x| f(x)).collect();
            used += xs.len();
            for (x, v) in xs.iter().zip(&fs) {
                if *v < best.0 {
                    best = (*v, x.clone());
                }
            }
            es.tell(&fs).expect("one value per candidate");
        }
        best
    }

    #[test]
    fn converges_on_a_shifted_ill_conditioned_quadratic() {
        let centre = [0.3, -1.2, 2.5, 0.7];
        let f = |x: &[f64]| -> f64 {
            x.iter()
                .zip(centre)
                .enumerate()
                .map(|(i, (v, c))| 10f64.powi(i as i32) * (v - c).powi(2))
                .sum()
        };
        let (value, x) = minimise(f, &[0.0; 4], 1.0, 3000);
        assert!(value < 1e-10, "f = {value}");
        for (v, c) in x.iter().zip(centre) {
            assert!((v - c).abs() < 1e-4, "{x:?}");
        }
    }

    #[test]
    fn converges_on_rosenbrock() {
        let f = |x: &[f64]| -> f64 {
            x.windows(2)
                .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
                .sum()
        };
        let (value, x) = minimise(f, &[-1.0, 0.5, -0.5, 0.0], 0.5, 8000);
        assert!(value < 1e-8, "f = {value} at {x:?}");
        for v in &x {
            assert!((v - 1.0).abs() < 1e-3, "{x:?}");
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_candidates() {
        let mut a = CmaEs::new(&[1.0, 2.0], 0.3, 11).expect("valid");
        let mut b = CmaEs::new(&[1.0, 2.0], 0.3, 11).expect("valid");
        for _ in 0..3 {
            let (xa, xb) = (a.ask(), b.ask());
            assert_eq!(xa, xb);
            let fs: Vec<f64> = xa.iter().map(|x| x[0] * x[0] + x[1]).collect();
            a.tell(&fs).expect("ok");
            b.tell(&fs).expect("ok");
        }
        let mut c = CmaEs::new(&[1.0, 2.0], 0.3, 12).expect("valid");
        assert_ne!(
            c.ask(),
            CmaEs::new(&[1.0, 2.0], 0.3, 11).expect("valid").ask()
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(CmaEs::new(&[], 1.0, 0).is_err());
        assert!(CmaEs::new(&[0.0], 0.0, 0).is_err());
        assert!(CmaEs::new(&[f64::NAN], 1.0, 0).is_err());
        let mut es = CmaEs::new(&[0.0, 0.0], 1.0, 0).expect("valid");
        let xs = es.ask();
        assert!(es.tell(&vec![0.0; xs.len() + 1]).is_err());
    }
}
