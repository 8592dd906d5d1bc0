//! The degree-2 NURBS with unit weights through the burr's points (Sec. IV-4): global
//! interpolation with chord-length parameters and knots by averaging (The NURBS Book,
//! eq. 9.5 and 9.8), as NURBS-Python's `interpolate_curve` computes it.

use nalgebra::Vector3;

/// A clamped B-spline (a NURBS with unit weights) in 3D.
#[derive(Debug, Clone)]
pub struct Curve {
    /// Degree.
    pub degree: usize,
    /// Knot vector, clamped, from 0 to 1.
    pub knots: Vec<f64>,
    /// Control points.
    pub control: Vec<Vector3<f64>>,
    /// Parameters at which the curve passes through the interpolated points.
    pub params: Vec<f64>,
}

/// The span index `i` with `knots[i] <= u < knots[i + 1]` (the last span for `u = 1`).
fn find_span(knots: &[f64], degree: usize, n_ctrl: usize, u: f64) -> usize {
    if u >= knots[n_ctrl] {
        return n_ctrl - 1;
    }
    let (mut lo, mut hi) = (degree, n_ctrl);
    let mut mid = (lo + hi) / 2;
    while u < knots[mid] || u >= knots[mid + 1] {
        if u < knots[mid] {
            hi = mid;
        } else {
            lo = mid;
        }
        mid = (lo + hi) / 2;
    }
    mid
}

/// The `degree + 1` non-zero basis functions at `u` in span `i` (The NURBS Book A2.2).
fn basis(knots: &[f64], degree: usize, i: usize, u: f64) -> Vec<f64> {
    let mut n = vec![0.0; degree + 1];
    let (mut left, mut right) = (vec![0.0; degree + 1], vec![0.0; degree + 1]);
    n[0] = 1.0;
    for j in 1..=degree {
        left[j] = u - knots[i + 1 - j];
        right[j] = knots[i + j] - u;
        let mut saved = 0.0;
        for r in 0..j {
            let denom = right[r + 1] + left[j - r];
            let temp = if denom == 0.0 { 0.0 } else { n[r] / denom };
            n[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        n[j] = saved;
    }
    n
}

impl Curve {
    /// Interpolates `points` with a curve of `degree` (lowered to `points.len() - 1`
    /// for too few points). `None` for fewer than two distinct points.
    pub fn interpolate(points: &[Vector3<f64>], degree: usize) -> Option<Self> {
        let n = points.len();
        if n < 2 {
            return None;
        }
        let p = degree.min(n - 1).max(1);
        let chords: Vec<f64> = points.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
        let total: f64 = chords.iter().sum();
        if total <= 0.0 {
            return None;
        }
        let mut params = Vec::with_capacity(n);
        params.push(0.0);
        let mut acc = 0.0;
        for c in &chords {
            acc += c / total;
            params.push(acc);
        }
        params[n - 1] = 1.0;
        // Knots by averaging (eq. 9.8).
        let mut knots = vec![0.0; p + 1];
        for j in 1..n - p {
            knots.push(params[j..j + p].iter().sum::<f64>() / p as f64);
        }
        knots.extend(std::iter::repeat_n(1.0, p + 1));
        // Solve N P = Q (dense, with partial pivoting; n is a few dozen).
        let mut a = vec![vec![0.0; n]; n];
        for (k, &u) in params.iter().enumerate() {
            let span = find_span(&knots, p, n, u);
            for (j, v) in basis(&knots, p, span, u).into_iter().enumerate() {
                a[k][span - p + j] = v;
            }
        }
        let control = solve(a, points.to_vec())?;
        Some(Self { degree: p, knots, control, params })
    }

    /// The point at `u` in `[0, 1]`.
    pub fn point(&self, u: f64) -> Vector3<f64> {
        let u = u.clamp(0.0, 1.0);
        let n = self.control.len();
        let span = find_span(&self.knots, self.degree, n, u);
        basis(&self.knots, self.degree, span, u)
            .iter()
            .enumerate()
            .map(|(j, b)| self.control[span - self.degree + j] * *b)
            .sum()
    }

    /// The first derivative at `u` (its direction is the tangent).
    pub fn derivative(&self, u: f64) -> Vector3<f64> {
        let (p, n) = (self.degree, self.control.len());
        if p == 0 || n < 2 {
            return Vector3::zeros();
        }
        // The derivative is a curve of degree p - 1 on the inner knots.
        let q: Vec<Vector3<f64>> = (0..n - 1)
            .map(|i| {
                let d = self.knots[i + p + 1] - self.knots[i + 1];
                if d == 0.0 { Vector3::zeros() } else { (self.control[i + 1] - self.control[i]) * (p as f64 / d) }
            })
            .collect();
        let dk = self.knots[1..self.knots.len() - 1].to_vec();
        if p == 1 {
            let span = find_span(&dk, 0, n - 1, u.clamp(0.0, 1.0));
            return q[span];
        }
        let d = Curve { degree: p - 1, knots: dk, control: q, params: Vec::new() };
        d.point(u)
    }

    /// Points every `step` along the curve (arc length, from a dense polyline), with the
    /// unit tangent at each, the last point included.
    pub fn sample(&self, step: f64) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        let dense = 64 * self.control.len().max(2);
        let us: Vec<f64> = (0..=dense).map(|k| k as f64 / dense as f64).collect();
        let pts: Vec<Vector3<f64>> = us.iter().map(|&u| self.point(u)).collect();
        let mut out = Vec::new();
        let mut next = 0.0;
        let mut acc = 0.0;
        for k in 0..pts.len() {
            if k > 0 {
                acc += (pts[k] - pts[k - 1]).norm();
            }
            if acc >= next || k == pts.len() - 1 {
                let t = self.derivative(us[k]);
                let t = if t.norm() > 0.0 { t.normalize() } else { t };
                if k == pts.len() - 1
                    && out.last().is_some_and(|(p, _): &(Vector3<f64>, _)| (p - pts[k]).norm() < step * 0.25)
                {
                    out.pop();
                }
                out.push((pts[k], t));
                next = acc + step;
            }
        }
        out
    }
}

#[allow(clippy::needless_range_loop)] // row operations read one row while writing another
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<Vector3<f64>>) -> Option<Vec<Vector3<f64>>> {
    let n = a.len();
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            if f != 0.0 {
                for k in col..n {
                    a[row][k] -= f * a[col][k];
                }
                let bc = b[col];
                b[row] -= bc * f;
            }
        }
    }
    let mut x = vec![Vector3::zeros(); n];
    for row in (0..n).rev() {
        let mut s = b[row];
        for k in row + 1..n {
            s -= x[k] * a[row][k];
        }
        x[row] = s / a[row][row];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_through_its_points_and_samples_evenly() {
        let pts: Vec<Vector3<f64>> =
            (0..9).map(|i| Vector3::new(i as f64 * 5.0, (i as f64 * 0.7).sin() * 8.0, 0.0)).collect();
        let c = Curve::interpolate(&pts, 2).unwrap();
        assert_eq!(c.knots.len(), pts.len() + 3);
        for (p, &u) in pts.iter().zip(&c.params) {
            assert!((c.point(u) - p).norm() < 1e-9, "{u}");
        }
        let s = c.sample(1.0);
        for w in s.windows(2) {
            let d = (w[1].0 - w[0].0).norm();
            assert!(d > 0.2 && d < 1.1, "{d}");
            assert!((w[0].1.norm() - 1.0).abs() < 1e-9);
        }
        // Two points: a line.
        let l = Curve::interpolate(&pts[..2], 2).unwrap();
        assert_eq!(l.degree, 1);
        assert!((l.point(0.5) - (pts[0] + pts[1]) / 2.0).norm() < 1e-9);
    }
}
