//! Two effective dimensions of an (n × d) feature matrix Ψ, both logged by the loops:
//! - `zeta`, the BPR paper's ζ (Definition 1 and its appendix estimator): the number of
//!   eigenvalues of (Ψ/√n)ᵀ(Ψ/√n) above ε (ε = 0.01), i.e. #{ i : σᵢ² / n > ε }.
//! - `srank`, Kumar et al. 2021 ("implicit under-parameterization"): with the singular values
//!   σ₁ ≥ σ₂ ≥ …, srank_δ = min { k : Σ_{i≤k} σᵢ ≥ (1 − δ) Σᵢ σᵢ }.
//!
//! Singular values come from the eigenvalues of the dim × dim Gram matrix (σ² = λ), computed
//! with a cyclic Jacobi eigensolver in f64 — the Gram matrix is symmetric PSD, so this is exact
//! to rounding and needs no linear-algebra dependency.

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
    let mut g = vec![0f64; n * n];
    for i in 0..n {
        for j in i..n {
            let d: f64 = vectors[i].iter().zip(&vectors[j]).map(|(a, b)| a * b).sum();
            g[i * n + j] = d;
            g[j * n + i] = d;
        }
    }
    let mut eig = jacobi_eigenvalues(g, n);
    eig.sort_by(|a, b| b.partial_cmp(a).unwrap_or(std::cmp::Ordering::Equal));
    eig.into_iter().map(|l| l.max(0.0).sqrt()).collect()
}

/// Both ranks of one feature matrix, from one eigen-decomposition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Rank {
    pub zeta: usize,
    pub srank: usize,
}

/// The paper's ζ (threshold `epsilon` on the eigenvalues of (Ψ/√n)ᵀ(Ψ/√n)) and Kumar et al.'s
/// srank (fraction `delta` of the singular-value mass left out) of a row-major (n × d) matrix.
pub fn rank(z: &[f32], rows: usize, cols: usize, epsilon: f64, delta: f64) -> Rank {
    let s = singular_values(z, rows, cols);
    Rank {
        zeta: paper_zeta_of(&s, rows, epsilon),
        srank: srank_of(&s, delta),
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

/// Eigenvalues of a symmetric n × n matrix (row-major) by cyclic Jacobi rotations.
fn jacobi_eigenvalues(mut a: Vec<f64>, n: usize) -> Vec<f64> {
    let scale: f64 = a
        .iter()
        .map(|x| x * x)
        .sum::<f64>()
        .sqrt()
        .max(f64::MIN_POSITIVE);
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j] * a[i * n + j])
            .sum::<f64>()
            .sqrt();
        if off <= 1e-14 * scale {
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
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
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
