//! Two effective dimensions of an (n × d) feature matrix Ψ, both logged by the loops:
//! - `zeta`, the BPR paper's ζ (Definition 1 and its appendix estimator): the number of
//!   eigenvalues of (Ψ/√n)ᵀ(Ψ/√n) above ε (ε = 0.01), i.e. #{ i : σᵢ² / n > ε }.
//! - `srank`, Kumar et al. 2021 ("implicit under-parameterization"): with the singular values
//!   σ₁ ≥ σ₂ ≥ …, srank_δ = min { k : Σ_{i≤k} σᵢ ≥ (1 − δ) Σᵢ σᵢ }.
//!
//! Singular values come from the eigenvalues of the dim × dim Gram matrix (σ² = λ), in f64:
//! Householder reduction to tridiagonal form, then the implicit QL iteration with Wilkinson
//! shifts (O(n³) once, where cyclic Jacobi costs O(n³) per sweep: a 1024-wide critic layer on a
//! 4096-row batch takes ~1 s instead of a minute). The Gram matrix is symmetric PSD, so this is
//! exact to rounding and needs no linear-algebra dependency; the unit tests check it against
//! Jacobi rotations.

/// Singular values of a row-major (rows × cols) matrix, descending. The Gram matrix is formed
/// on the shorter side (ZᵀZ or ZZᵀ have the same non-zero eigenvalues), so a 256 × 1024 batch
/// of critic features costs a 256 × 256 eigenproblem.
pub fn singular_values(z: &[f32], rows: usize, cols: usize) -> Vec<f64> {
    assert_eq!(z.len(), rows * cols);
    // Vectors whose pairwise dot products form the Gram matrix: columns of Z, or rows of Z.
    let (n, len) = (rows.min(cols), rows.max(cols));
    let vectors: Vec<Vec<f64>> = if cols <= rows {
        (0..cols)
            .map(|j| (0..rows).map(|r| z[r * cols + j] as f64).collect())
            .collect()
    } else {
        (0..rows)
            .map(|r| z[r * cols..][..cols].iter().map(|&v| v as f64).collect())
            .collect()
    };
    debug_assert!(vectors.iter().all(|v| v.len() == len));
    // Row i of the upper triangle per task (rows are independent).
    use rayon::prelude::*;
    let upper: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|i| {
            (i..n)
                .map(|j| vectors[i].iter().zip(&vectors[j]).map(|(a, b)| a * b).sum())
                .collect()
        })
        .collect();
    let mut g = vec![0f64; n * n];
    for (i, row) in upper.iter().enumerate() {
        for (off, &d) in row.iter().enumerate() {
            g[i * n + i + off] = d;
            g[(i + off) * n + i] = d;
        }
    }
    let mut eig = symmetric_eigenvalues(g, n);
    eig.sort_by(|a, b| b.partial_cmp(a).unwrap_or(std::cmp::Ordering::Equal));
    eig.into_iter().map(|l| l.max(0.0).sqrt()).collect()
}

/// Both ranks of one feature matrix, from one eigen-decomposition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Rank {
    pub zeta: usize,
    pub srank: usize,
}

/// The paper's ζ (threshold `zeta_epsilon` on the eigenvalues of (Ψ/√n)ᵀ(Ψ/√n)) and Kumar et
/// al.'s srank (fraction `srank_delta` of the singular-value mass left out) of a row-major
/// (n × d) matrix.
pub fn rank(z: &[f32], rows: usize, cols: usize, settings: &crate::config::RankSettings) -> Rank {
    let s = singular_values(z, rows, cols);
    Rank {
        zeta: paper_zeta_of(&s, rows, settings.zeta_epsilon),
        srank: srank_of(&s, settings.srank_delta),
    }
}

/// The paper's ζ: eigenvalues σᵢ²/n of (Ψ/√n)ᵀ(Ψ/√n) strictly above `epsilon`.
pub fn paper_zeta(z: &[f32], rows: usize, cols: usize, epsilon: f64) -> usize {
    paper_zeta_of(&singular_values(z, rows, cols), rows, epsilon)
}

fn paper_zeta_of(s: &[f64], n: usize, epsilon: f64) -> usize {
    s.iter().filter(|&&v| v * v / n as f64 > epsilon).count()
}

/// srank_δ of a feature matrix (Kumar et al.). A matrix of zeros has srank 0.
pub fn effective_dimension(z: &[f32], rows: usize, cols: usize, delta: f64) -> usize {
    srank_of(&singular_values(z, rows, cols), delta)
}

fn srank_of(s: &[f64], delta: f64) -> usize {
    let total: f64 = s.iter().sum();
    if total <= 0.0 {
        return 0;
    }
    let mut acc = 0.0;
    for (k, v) in s.iter().enumerate() {
        acc += v;
        if acc >= (1.0 - delta) * total {
            return k + 1;
        }
    }
    s.len()
}

/// Eigenvalues of a symmetric n × n matrix (row-major): Householder tridiagonalisation, then
/// implicit QL.
fn symmetric_eigenvalues(a: Vec<f64>, n: usize) -> Vec<f64> {
    let (mut d, mut e) = tridiagonalise(a, n);
    tridiagonal_ql(&mut d, &mut e);
    d
}

/// Reduce a symmetric matrix to tridiagonal form by Householder reflections H = I − 2vvᵀ
/// applied from both sides: returns the diagonal and the off-diagonal (e[i] couples i and i+1;
/// e[n−1] = 0). Eigenvalues are unchanged (similarity transforms).
fn tridiagonalise(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut e = vec![0f64; n];
    let mut v = vec![0f64; n];
    let mut w = vec![0f64; n];
    for k in 0..n.saturating_sub(2) {
        // x = column k below the diagonal; reflect it onto alpha·e₁.
        let norm = (k + 1..n).map(|i| a[i * n + k].powi(2)).sum::<f64>().sqrt();
        if norm == 0.0 {
            e[k] = 0.0;
            continue;
        }
        let x0 = a[(k + 1) * n + k];
        let alpha = if x0 > 0.0 { -norm } else { norm };
        for i in k + 1..n {
            v[i] = a[i * n + k];
        }
        v[k + 1] -= alpha;
        let vnorm = (k + 1..n).map(|i| v[i] * v[i]).sum::<f64>().sqrt();
        if vnorm == 0.0 {
            e[k] = x0;
            continue;
        }
        for x in &mut v[k + 1..n] {
            *x /= vnorm;
        }
        // p = A v on the trailing block, K = vᵀp, w = p − K v; A ← A − 2(v wᵀ + w vᵀ).
        for i in k + 1..n {
            w[i] = (k + 1..n).map(|j| a[i * n + j] * v[j]).sum();
        }
        let kk: f64 = (k + 1..n).map(|i| v[i] * w[i]).sum();
        for i in k + 1..n {
            w[i] -= kk * v[i];
        }
        for i in k + 1..n {
            for j in k + 1..n {
                a[i * n + j] -= 2.0 * (v[i] * w[j] + w[i] * v[j]);
            }
        }
        e[k] = alpha;
    }
    if n >= 2 {
        e[n - 2] = a[(n - 1) * n + n - 2];
    }
    let d = (0..n).map(|i| a[i * n + i]).collect();
    (d, e)
}

/// Eigenvalues of the symmetric tridiagonal matrix (diagonal `d`, off-diagonal `e`, e[i]
/// between i and i+1) by the implicit QL iteration with Wilkinson shifts, in place in `d`.
fn tridiagonal_ql(d: &mut [f64], e: &mut [f64]) {
    let n = d.len();
    for l in 0..n {
        for _iteration in 0..100 {
            // The first negligible off-diagonal at or after l splits the matrix there.
            let mut m = l;
            while m + 1 < n {
                let scale = d[m].abs() + d[m + 1].abs();
                if e[m].abs() <= f64::EPSILON * scale {
                    break;
                }
                m += 1;
            }
            if m == l {
                break;
            }
            // Shift: the eigenvalue of the leading 2×2 block nearer d[l].
            let g0 = (d[l + 1] - d[l]) / (2.0 * e[l]);
            let r0 = g0.hypot(1.0);
            let mut g = d[m] - d[l] + e[l] / (g0 + r0.copysign(g0));
            let (mut s, mut c, mut p) = (1.0f64, 1.0f64, 0.0f64);
            let mut deflated = false;
            for i in (l..m).rev() {
                let f = s * e[i];
                let b = c * e[i];
                let r = f.hypot(g);
                e[i + 1] = r;
                if r == 0.0 {
                    // Underflow: the matrix splits here; restart the sweep.
                    d[i + 1] -= p;
                    e[m] = 0.0;
                    deflated = true;
                    break;
                }
                s = f / r;
                c = g / r;
                g = d[i + 1] - p;
                let r = (d[i] - g) * s + 2.0 * c * b;
                p = s * r;
                d[i + 1] = g + p;
                g = c * r - b;
            }
            if deflated {
                continue;
            }
            d[l] -= p;
            e[l] = g;
            e[m] = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Eigenvalues of a symmetric n × n matrix (row-major) by cyclic Jacobi rotations: slow
    /// and simple, the reference for the tridiagonal solver.
    fn jacobi_eigenvalues(mut a: Vec<f64>, n: usize) -> Vec<f64> {
        for _sweep in 0..100 {
            let off: f64 = (0..n)
                .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
                .map(|(i, j)| a[i * n + j] * a[i * n + j])
                .sum::<f64>();
            if off <= 1e-28 {
                break;
            }
            for p in 0..n {
                for q in p + 1..n {
                    let apq = a[p * n + q];
                    if apq.abs() <= 1e-300 {
                        continue;
                    }
                    let (app, aqq) = (a[p * n + p], a[q * n + q]);
                    let theta = (aqq - app) / (2.0 * apq);
                    let t = if theta == 0.0 {
                        1.0
                    } else {
                        theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                    };
                    let c = 1.0 / (t * t + 1.0).sqrt();
                    let s = t * c;
                    for k in 0..n {
                        let (akp, akq) = (a[k * n + p], a[k * n + q]);
                        a[k * n + p] = c * akp - s * akq;
                        a[k * n + q] = s * akp + c * akq;
                    }
                    for k in 0..n {
                        let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                        a[p * n + k] = c * apk - s * aqk;
                        a[q * n + k] = s * apk + c * aqk;
                    }
                }
            }
        }
        (0..n).map(|i| a[i * n + i]).collect()
    }

    #[test]
    fn tridiagonal_ql_matches_jacobi_on_gram_matrices_with_repeated_and_zero_eigenvalues() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for &(n, rank) in &[(1, 1), (2, 2), (5, 5), (17, 4), (40, 40), (64, 13)] {
            // A rank-deficient PSD Gram matrix (zero eigenvalues repeated n − rank times).
            let x: Vec<f64> = (0..rank * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut g = vec![0f64; n * n];
            for i in 0..n {
                for j in 0..n {
                    g[i * n + j] = (0..rank).map(|r| x[r * n + i] * x[r * n + j]).sum();
                }
            }
            let sorted = |mut v: Vec<f64>| {
                v.sort_by(|a, b| b.total_cmp(a));
                v
            };
            let want = sorted(jacobi_eigenvalues(g.clone(), n));
            let got = sorted(symmetric_eigenvalues(g, n));
            let scale = want[0].abs().max(1.0);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-9 * scale,
                    "n {n} rank {rank} λ{i}: {a} vs {b}"
                );
            }
        }
    }
}
