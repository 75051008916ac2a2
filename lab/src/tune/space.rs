//! The searched parameters of a gain set, their bounds, and the map between a gain
//! set's values and the unit cube the search works in: u = ln(v / lo) / ln(hi / lo), so
//! that a step in u is a factor in the gain (gains span decades; a factor is what
//! matters to the loop).

use dualv_config::GainSet;
use dualv_controller::LawKind;

/// One searched key of a `[gains.NAME]` set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    Ks,
    Alpha1,
    Alpha2,
    Beta,
    AdaptGain(usize),
    AdaptGainTorque(usize),
}

impl Param {
    /// The key as the TOML names it (`adapt_gain[1]` for an array element).
    pub fn key(self) -> String {
        match self {
            Param::Ks => "ks".into(),
            Param::Alpha1 => "alpha1".into(),
            Param::Alpha2 => "alpha2".into(),
            Param::Beta => "beta".into(),
            Param::AdaptGain(i) => format!("adapt_gain[{i}]"),
            Param::AdaptGainTorque(i) => format!("adapt_gain_torque[{i}]"),
        }
    }
    pub fn get(self, g: &GainSet) -> f64 {
        match self {
            Param::Ks => g.ks,
            Param::Alpha1 => g.alpha1,
            Param::Alpha2 => g.alpha2,
            Param::Beta => g.beta,
            Param::AdaptGain(i) => g.adapt_gain[i],
            Param::AdaptGainTorque(i) => g.adapt_gain_torque[i],
        }
    }
    pub fn set(self, g: &mut GainSet, v: f64) {
        match self {
            Param::Ks => g.ks = v,
            Param::Alpha1 => g.alpha1 = v,
            Param::Alpha2 => g.alpha2 = v,
            Param::Beta => g.beta = v,
            Param::AdaptGain(i) => g.adapt_gain[i] = v,
            Param::AdaptGainTorque(i) => g.adapt_gain_torque[i] = v,
        }
    }
}

/// Fixed bounds of the RISE gains (units of `[gains.*]`): wide enough to hold `soft`
/// and `paper` with a decade to spare where the loop stays meaningful.
pub const RISE_BOUNDS: [(Param, f64, f64); 4] = [
    (Param::Ks, 0.05, 200.0),
    (Param::Alpha1, 1.0, 1000.0),
    (Param::Alpha2, 0.1, 1000.0),
    (Param::Beta, 0.01, 500.0),
];

/// Adaptation gains are searched within this factor either side of the default set's.
pub const ADAPT_FACTOR: f64 = 100.0;

/// One searched dimension.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dimension {
    pub param: Param,
    pub lo: f64,
    pub hi: f64,
}

/// The searched dimensions, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchSpace {
    pub dims: Vec<Dimension>,
}

impl SearchSpace {
    /// The RISE gains, plus the adaptation gains the law uses, around `default`.
    pub fn for_law(law: LawKind, default: &GainSet) -> Result<Self, String> {
        let mut dims: Vec<Dimension> = RISE_BOUNDS
            .iter()
            .map(|&(param, lo, hi)| Dimension { param, lo, hi })
            .collect();
        let adapt = match law {
            LawKind::Rise => vec![],
            LawKind::RiseAdaptive => vec![Param::AdaptGain(0), Param::AdaptGain(1)],
            LawKind::RiseAdaptiveTorque => {
                vec![Param::AdaptGainTorque(0), Param::AdaptGainTorque(1)]
            }
            LawKind::Pd | LawKind::ComputedTorque => {
                return Err(format!(
                    "--law {} has no RISE gains to tune: allowed rise, rise-adaptive, rise-adaptive-torque",
                    law.name()
                ));
            }
        };
        for param in adapt {
            let v = param.get(default);
            if !(v > 0.0 && v.is_finite()) {
                return Err(format!(
                    "the default set's {} = {v} must be positive to search around it",
                    param.key()
                ));
            }
            dims.push(Dimension {
                param,
                lo: v / ADAPT_FACTOR,
                hi: v * ADAPT_FACTOR,
            });
        }
        Ok(SearchSpace { dims })
    }

    pub fn len(&self) -> usize {
        self.dims.len()
    }
    pub fn is_empty(&self) -> bool {
        self.dims.is_empty()
    }

    /// The set's searched values, in dimension order.
    pub fn values_of(&self, g: &GainSet) -> Vec<f64> {
        self.dims.iter().map(|d| d.param.get(g)).collect()
    }

    /// `base` with the searched keys replaced by `values`.
    pub fn apply(&self, base: &GainSet, values: &[f64]) -> GainSet {
        let mut g = base.clone();
        for (d, v) in self.dims.iter().zip(values) {
            d.param.set(&mut g, *v);
        }
        g
    }

    /// Values → unit coordinates (a value outside its bounds maps outside [0, 1]; a
    /// non-positive one to −∞, which [`SearchSpace::from_unit`] clamps to the bound).
    pub fn to_unit(&self, values: &[f64]) -> Vec<f64> {
        self.dims
            .iter()
            .zip(values)
            .map(|(d, v)| (v / d.lo).ln() / (d.hi / d.lo).ln())
            .collect()
    }

    /// Unit coordinates → values, each clamped into its bounds.
    pub fn from_unit(&self, unit: &[f64]) -> Vec<f64> {
        self.dims
            .iter()
            .zip(unit)
            .map(|(d, u)| {
                let u = if u.is_nan() { 0.5 } else { *u };
                if u <= 0.0 {
                    d.lo
                } else if u >= 1.0 {
                    d.hi
                } else {
                    (d.lo.ln() + u * (d.hi / d.lo).ln()).exp().clamp(d.lo, d.hi)
                }
            })
            .collect()
    }

    /// Squared distance of `unit` outside the cube (0 inside): the search adds it to a
    /// candidate's value, so that the strategy is pulled back inside.
    pub fn outside(unit: &[f64]) -> f64 {
        unit.iter()
            .map(|u| {
                if u.is_nan() {
                    1.0
                } else {
                    (u - u.clamp(0.0, 1.0)).powi(2)
                }
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn soft() -> GainSet {
        dualv_config::Config::embedded_default().gains["soft"].clone()
    }

    #[test]
    fn each_law_searches_its_own_adaptation_gains() {
        let keys = |law| -> Vec<String> {
            SearchSpace::for_law(law, &soft())
                .expect("RISE family")
                .dims
                .iter()
                .map(|d| d.param.key())
                .collect()
        };
        assert_eq!(keys(LawKind::Rise), ["ks", "alpha1", "alpha2", "beta"]);
        assert_eq!(
            keys(LawKind::RiseAdaptiveTorque)[4..],
            ["adapt_gain_torque[0]", "adapt_gain_torque[1]"]
        );
        assert_eq!(
            keys(LawKind::RiseAdaptive)[4..],
            ["adapt_gain[0]", "adapt_gain[1]"]
        );
        let e = SearchSpace::for_law(LawKind::Pd, &soft()).expect_err("no RISE gains");
        assert!(e.contains("--law pd") && e.contains("allowed rise"), "{e}");
    }

    #[test]
    fn log_space_round_trips_and_clamps() {
        let s = SearchSpace::for_law(LawKind::RiseAdaptiveTorque, &soft()).expect("ok");
        let v = s.values_of(&soft());
        let u = s.to_unit(&v);
        assert!(u.iter().all(|u| (0.0..=1.0).contains(u)), "{u:?}");
        // Adaptation gains sit in the middle of their ±100× range.
        assert!((u[4] - 0.5).abs() < 1e-12 && (u[5] - 0.5).abs() < 1e-12);
        let back = s.from_unit(&u);
        for (a, b) in v.iter().zip(&back) {
            assert!((a - b).abs() <= 1e-12 * a.abs(), "{a} vs {b}");
        }
        // A step of 1/ln(hi/lo)·ln 2 in u doubles the gain.
        let d = s.dims[0];
        let mut u2 = u.clone();
        u2[0] += 2f64.ln() / (d.hi / d.lo).ln();
        assert!((s.from_unit(&u2)[0] / v[0] - 2.0).abs() < 1e-12);
        // Outside the cube: clamped to the bounds, and a positive distance.
        let out = s.from_unit(&[-0.5, 1.5, 0.5, f64::NAN, 0.0, 1.0]);
        assert_eq!(out[0], d.lo);
        assert_eq!(out[1], s.dims[1].hi);
        assert!(out[3] > s.dims[3].lo && out[3] < s.dims[3].hi);
        assert!((SearchSpace::outside(&[-0.5, 1.5, 0.5]) - 0.5).abs() < 1e-12);
        assert_eq!(SearchSpace::outside(&u), 0.0);
    }

    #[test]
    fn apply_replaces_only_the_searched_keys() {
        let s = SearchSpace::for_law(LawKind::Rise, &soft()).expect("ok");
        let g = s.apply(&soft(), &[5.0, 40.0, 2.0, 4.0]);
        assert_eq!((g.ks, g.alpha1, g.alpha2, g.beta), (5.0, 40.0, 2.0, 4.0));
        assert_eq!(g.adapt_gain_torque, soft().adapt_gain_torque);
        assert_eq!(g.pd_kp, soft().pd_kp);
    }
}
