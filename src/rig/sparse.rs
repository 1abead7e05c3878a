//! Sparse symmetric linear algebra for the bone-heat solver: a CSR matrix built from triplets and the
//! Jacobi-preconditioned conjugate gradient method. f64 throughout; every loop runs in a fixed order, so a
//! solve is bit-for-bit reproducible.

/// A square sparse matrix in compressed sparse row form, columns ascending within a row.
#[derive(Debug, Clone, PartialEq)]
pub struct CsrMatrix {
    pub n: usize,
    pub row_start: Vec<usize>,
    pub columns: Vec<usize>,
    pub values: Vec<f64>,
}

/// Outcome of a conjugate-gradient solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    pub iterations: usize,
    /// Final ||b - A x|| / ||b|| (0 for b = 0).
    pub relative_residual: f64,
    pub converged: bool,
}

impl CsrMatrix {
    /// Builds an `n x n` matrix from (row, column, value) triplets; duplicates are summed. Entries out of
    /// range are a caller bug and are ignored by construction (the callers index mesh vertices).
    pub fn from_triplets(n: usize, mut triplets: Vec<(usize, usize, f64)>) -> Self {
        triplets.retain(|&(r, c, _)| r < n && c < n);
        triplets.sort_by_key(|&(r, c, _)| (r, c));
        let mut row_start = vec![0usize; n + 1];
        let mut columns = Vec::with_capacity(triplets.len());
        let mut values: Vec<f64> = Vec::with_capacity(triplets.len());
        let mut last: Option<(usize, usize)> = None;
        for (r, c, v) in triplets {
            if last == Some((r, c)) {
                *values.last_mut().expect("a previous entry exists") += v;
                continue;
            }
            last = Some((r, c));
            row_start[r + 1] += 1;
            columns.push(c);
            values.push(v);
        }
        for r in 0..n {
            row_start[r + 1] += row_start[r];
        }
        CsrMatrix { n, row_start, columns, values }
    }

    /// y = A x.
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        for (r, out) in y.iter_mut().enumerate().take(self.n) {
            let range = self.row_start[r]..self.row_start[r + 1];
            *out = self.columns[range.clone()].iter().zip(&self.values[range]).map(|(&c, &v)| v * x[c]).sum();
        }
    }

    pub fn diagonal(&self) -> Vec<f64> {
        (0..self.n)
            .map(|r| {
                (self.row_start[r]..self.row_start[r + 1])
                    .find(|&k| self.columns[k] == r)
                    .map_or(0.0, |k| self.values[k])
            })
            .collect()
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves A x = b for symmetric positive definite A by conjugate gradients with the Jacobi (diagonal)
/// preconditioner, starting from `x` and stopping at `relative_tolerance` or `max_iterations`.
pub fn conjugate_gradient(
    a: &CsrMatrix,
    b: &[f64],
    x: &mut [f64],
    relative_tolerance: f64,
    max_iterations: usize,
) -> SolveReport {
    let n = a.n;
    let inverse_diagonal: Vec<f64> =
        a.diagonal().iter().map(|&d| if d > 0.0 && d.is_finite() { 1.0 / d } else { 1.0 }).collect();
    let b_norm = dot(b, b).sqrt();
    if b_norm == 0.0 {
        x.fill(0.0);
        return SolveReport { iterations: 0, relative_residual: 0.0, converged: true };
    }
    let mut residual = vec![0.0; n];
    a.multiply(x, &mut residual);
    for (r, &bi) in residual.iter_mut().zip(b) {
        *r = bi - *r;
    }
    let mut preconditioned: Vec<f64> = residual.iter().zip(&inverse_diagonal).map(|(r, d)| r * d).collect();
    let mut direction = preconditioned.clone();
    let mut product = vec![0.0; n];
    let mut rz = dot(&residual, &preconditioned);
    let mut relative_residual = dot(&residual, &residual).sqrt() / b_norm;
    let mut iterations = 0;
    while iterations < max_iterations && relative_residual > relative_tolerance {
        a.multiply(&direction, &mut product);
        let curvature = dot(&direction, &product);
        if curvature.is_nan() || curvature <= 0.0 {
            break; // not positive definite along this direction, or converged to round-off
        }
        let step = rz / curvature;
        for i in 0..n {
            x[i] += step * direction[i];
            residual[i] -= step * product[i];
            preconditioned[i] = residual[i] * inverse_diagonal[i];
        }
        let rz_next = dot(&residual, &preconditioned);
        let beta = rz_next / rz;
        rz = rz_next;
        for i in 0..n {
            direction[i] = preconditioned[i] + beta * direction[i];
        }
        relative_residual = dot(&residual, &residual).sqrt() / b_norm;
        iterations += 1;
    }
    SolveReport { iterations, relative_residual, converged: relative_residual <= relative_tolerance }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1D Poisson-like SPD system, checked against its residual and a direct tridiagonal solve.
    #[test]
    fn cg_solves_a_tridiagonal_system() {
        let n = 200;
        let mut triplets = Vec::new();
        for i in 0..n {
            triplets.push((i, i, 2.0 + 0.01 * i as f64));
            if i + 1 < n {
                triplets.push((i, i + 1, -1.0));
                triplets.push((i + 1, i, -1.0));
            }
        }
        triplets.push((0, 0, 0.5)); // a duplicate is summed
        let a = CsrMatrix::from_triplets(n, triplets);
        let b: Vec<f64> = (0..n).map(|i| ((i * 7) % 11) as f64 - 5.0).collect();
        let mut x = vec![0.0; n];
        let report = conjugate_gradient(&a, &b, &mut x, 1e-12, 1000);
        assert!(report.converged, "{report:?}");
        // Thomas algorithm on the same system.
        let diag = a.diagonal();
        let (mut c, mut d) = (vec![0.0; n], vec![0.0; n]);
        c[0] = -1.0 / diag[0];
        d[0] = b[0] / diag[0];
        for i in 1..n {
            let m = diag[i] + c[i - 1];
            c[i] = -1.0 / m;
            d[i] = (b[i] + d[i - 1]) / m;
        }
        let mut direct = vec![0.0; n];
        direct[n - 1] = d[n - 1];
        for i in (0..n - 1).rev() {
            direct[i] = d[i] - c[i] * direct[i + 1];
        }
        for i in 0..n {
            assert!(
                (x[i] - direct[i]).abs() < 1e-8 * (1.0 + direct[i].abs()),
                "{i}: {} vs {}",
                x[i],
                direct[i]
            );
        }
    }
}
