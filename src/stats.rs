//! Aggregate statistics the way offline-RL papers report them (Agarwal et al. 2021, rliable):
//! IQM (the mean of the middle 50%, scipy's `trim_mean(x, 0.25)`), median and mean, each with a
//! 95% percentile-bootstrap confidence interval over runs (5000 resamples, seeded).

use rand::Rng;

/// Mean and (population) standard deviation.
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn sorted(x: &[f64]) -> Vec<f64> {
    let mut s = x.to_vec();
    s.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    s
}

pub fn median(x: &[f64]) -> f64 {
    let s = sorted(x);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Interquartile mean: drop ⌊0.25·n⌋ values from each end, average the rest.
pub fn iqm(x: &[f64]) -> f64 {
    let s = sorted(x);
    let cut = s.len() / 4;
    mean(&s[cut..s.len() - cut])
}

/// numpy's default (linear) percentile, q in [0, 100].
pub fn percentile(x: &[f64], q: f64) -> f64 {
    let s = sorted(x);
    let pos = q / 100.0 * (s.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    s[lo] + (s[hi] - s[lo]) * (pos - lo as f64)
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub enum Statistic {
    Iqm,
    Median,
    Mean,
}

impl Statistic {
    pub fn name(self) -> &'static str {
        match self {
            Self::Iqm => "IQM",
            Self::Median => "median",
            Self::Mean => "mean",
        }
    }
    pub fn of(self, x: &[f64]) -> f64 {
        match self {
            Self::Iqm => iqm(x),
            Self::Median => median(x),
            Self::Mean => mean(x),
        }
    }
}

/// A point estimate with its 95% confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

/// The percentile bootstrap from given resamples (each a list of indices into `x`).
pub fn bootstrap_from(x: &[f64], stat: Statistic, resamples: &[Vec<usize>]) -> Estimate {
    let stats: Vec<f64> = resamples
        .iter()
        .map(|idx| stat.of(&idx.iter().map(|&i| x[i]).collect::<Vec<_>>()))
        .collect();
    Estimate {
        value: stat.of(x),
        lo: percentile(&stats, 2.5),
        hi: percentile(&stats, 97.5),
    }
}

/// Resample indices drawn uniformly with replacement from the seeded generator.
pub fn resample_indices(n: usize, count: usize, seed: u64) -> Vec<Vec<usize>> {
    let mut rng = crate::rng::rng_for(seed, crate::rng::stream::BOOTSTRAP, 0);
    (0..count)
        .map(|_| (0..n).map(|_| rng.random_range(0..n)).collect())
        .collect()
}

/// `stat` of `x` with a 95% percentile-bootstrap CI (5000 resamples by default in reports).
pub fn bootstrap(x: &[f64], stat: Statistic, resamples: usize, seed: u64) -> Estimate {
    bootstrap_from(x, stat, &resample_indices(x.len(), resamples, seed))
}
