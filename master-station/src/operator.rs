//! A small simulated operator, private to the station until the `sim` crate's operator lands:
//! `F_h = Kp (x_ref - x) + Kd (v_ref - xd)`, the reference moving at constant speed along a
//! polyline (the paper's W path by default), back and forth.

use control::nalgebra::Vector2;

/// The paper's W path in the task frame, m.
pub const W_PATH_M: [[f64; 2]; 5] = [
    [0.41, 0.12],
    [0.465, -0.18],
    [0.52, 0.0],
    [0.575, -0.18],
    [0.63, 0.12],
];

/// A polyline with arc-length parametrisation.
#[derive(Debug, Clone)]
pub struct Path {
    points: Vec<Vector2<f64>>,
    cumulative: Vec<f64>,
}

/// A path file or point list that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum PathError {
    /// Fewer than two distinct points.
    #[error("a path needs at least two distinct points")]
    TooShort,
    /// A non-finite or unparsable coordinate.
    #[error("line {line}: expected `x,y` in metres, got {text:?}")]
    BadLine {
        /// 1-based line number.
        line: usize,
        /// The offending line.
        text: String,
    },
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

impl Path {
    /// A path through `points` (at least two, finite).
    pub fn new(points: &[[f64; 2]]) -> Result<Self, PathError> {
        let points: Vec<Vector2<f64>> = points.iter().map(|p| Vector2::new(p[0], p[1])).collect();
        let mut cumulative = vec![0.0];
        for w in points.windows(2) {
            let last = cumulative.last().copied().unwrap_or(0.0);
            cumulative.push(last + (w[1] - w[0]).norm());
        }
        let ok = points.len() >= 2
            && points.iter().all(|p| p.iter().all(|v| v.is_finite()))
            && cumulative.last().copied().unwrap_or(0.0) > 0.0;
        if !ok {
            return Err(PathError::TooShort);
        }
        Ok(Self { points, cumulative })
    }

    /// The W path.
    #[must_use]
    pub fn w_path() -> Self {
        match Self::new(&W_PATH_M) {
            Ok(p) => p,
            // Constant data with a unit test: not reachable from input.
            Err(_) => unreachable!("the W path is valid"),
        }
    }

    /// Reads `x,y` lines (m); blank lines, `#` comments and a non-numeric header are skipped.
    pub fn from_csv_file(path: &str) -> Result<Self, PathError> {
        let text = std::fs::read_to_string(path).map_err(|source| PathError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut points = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut it = line.split(',').map(|s| s.trim().parse::<f64>());
            match (it.next(), it.next(), it.next()) {
                (Some(Ok(x)), Some(Ok(y)), None) if x.is_finite() && y.is_finite() => {
                    points.push([x, y]);
                }
                _ if i == 0 => {} // header
                _ => {
                    return Err(PathError::BadLine {
                        line: i + 1,
                        text: line.to_owned(),
                    });
                }
            }
        }
        Self::new(&points)
    }

    /// Total length, m.
    #[must_use]
    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    /// First point.
    #[must_use]
    pub fn start(&self) -> Vector2<f64> {
        self.points[0]
    }

    /// Position and unit tangent at arc length `s` (clamped). Never allocates.
    #[must_use]
    pub fn at(&self, s: f64) -> (Vector2<f64>, Vector2<f64>) {
        let s = s.clamp(0.0, self.length());
        let mut i = 0;
        while i + 2 < self.cumulative.len() && self.cumulative[i + 1] < s {
            i += 1;
        }
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = self.cumulative[i + 1] - self.cumulative[i];
        let tangent = if seg > 0.0 {
            (b - a) / seg
        } else {
            Vector2::zeros()
        };
        (a + tangent * (s - self.cumulative[i]), tangent)
    }
}

/// The operator: reference progress along the path and the hand's PD.
#[derive(Debug, Clone)]
pub struct Operator {
    path: Path,
    kp: f64,
    kd: f64,
    speed: f64,
    /// Distance travelled along the path (unfolded, back and forth), m.
    pub travelled_m: f64,
}

impl Operator {
    /// An operator at the start of `path`.
    #[must_use]
    pub fn new(path: Path, kp: f64, kd: f64, speed: f64) -> Self {
        Self {
            path,
            kp,
            kd,
            speed,
            travelled_m: 0.0,
        }
    }

    /// The path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reference position and velocity (task frame) now, and advances the reference by `dt`
    /// if `moving`.
    pub fn reference(&mut self, moving: bool, dt: f64) -> (Vector2<f64>, Vector2<f64>) {
        let len = self.path.length();
        let lap = self.travelled_m.rem_euclid(2.0 * len);
        let (s, dir) = if lap <= len {
            (lap, 1.0)
        } else {
            (2.0 * len - lap, -1.0)
        };
        let (x, t) = self.path.at(s);
        let v = if moving {
            t * (dir * self.speed)
        } else {
            Vector2::zeros()
        };
        if moving {
            self.travelled_m += self.speed * dt;
        }
        (x, v)
    }

    /// The hand force on the master (master frame, all arguments in the master frame).
    #[must_use]
    pub fn force(
        &self,
        x_ref: &Vector2<f64>,
        v_ref: &Vector2<f64>,
        x: &Vector2<f64>,
        xd: &Vector2<f64>,
    ) -> Vector2<f64> {
        (x_ref - x) * self.kp + (v_ref - xd) * self.kd
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_goes_back_and_forth() {
        let mut op = Operator::new(Path::w_path(), 60.0, 6.0, 0.02);
        let len = op.path().length();
        let (x0, _) = op.reference(false, 0.0);
        assert!((x0 - Vector2::new(0.41, 0.12)).norm() < 1e-12);
        op.travelled_m = len;
        let (x, _) = op.reference(false, 0.0);
        assert!((x - Vector2::new(0.63, 0.12)).norm() < 1e-9);
        op.travelled_m = 2.0 * len - 1e-9;
        let (x, v) = op.reference(true, 0.0);
        assert!((x - x0).norm() < 1e-6);
        assert!(v.norm() > 0.019);
    }

    #[test]
    fn bad_paths_are_errors() {
        assert!(Path::new(&[[0.0, 0.0]]).is_err());
        assert!(Path::new(&[[0.0, 0.0], [0.0, 0.0]]).is_err());
        assert!(Path::new(&[[0.0, 0.0], [f64::NAN, 0.0]]).is_err());
    }
}
