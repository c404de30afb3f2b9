//! Effective dimension ζ of a feature matrix (Kumar et al. 2021, "implicit
//! under-parameterization", as used by the BPR paper): with the singular values σ₁ ≥ σ₂ ≥ … of
//! the (batch × dim) features, ζ_ε = min { k : Σ_{i≤k} σᵢ ≥ (1 − ε) Σᵢ σᵢ }.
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

/// ζ_ε of a feature matrix. A matrix of zeros has ζ = 0.
pub fn effective_dimension(z: &[f32], rows: usize, cols: usize, epsilon: f64) -> usize {
    let s = singular_values(z, rows, cols);
    let total: f64 = s.iter().sum();
    if total <= 0.0 {
        return 0;
    }
    let mut acc = 0.0;
    for (k, v) in s.iter().enumerate() {
        acc += v;
        if acc >= (1.0 - epsilon) * total {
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
