//! Reference paths in the task (slave) frame: polylines parametrised by arc length. Reading
//! a path file is the caller's business: [`Path::from_csv_str`] parses its text.

use nalgebra::Vector2;

/// Why a path could not be built or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// A CSV line is not `x,y` with two numbers.
    #[error("{path}:{line}: expected `x,y` in metres, got {text:?}")]
    Malformed {
        /// File name.
        path: String,
        /// 1-based line number.
        line: usize,
        /// The offending text.
        text: String,
    },
    /// A coordinate is NaN or infinite.
    #[error("{path}:{line}: coordinate is not finite ({text:?})")]
    NonFinite {
        /// File name.
        path: String,
        /// 1-based line number.
        line: usize,
        /// The offending text.
        text: String,
    },
    /// Fewer than two distinct waypoints.
    #[error("path {path} needs at least two distinct waypoints, found {found}")]
    TooShort {
        /// File name.
        path: String,
        /// Distinct waypoints found.
        found: usize,
    },
}

/// A polyline with cumulative arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    /// Waypoints, m (consecutive duplicates removed).
    pub points: Vec<Vector2<f64>>,
    /// Arc length at each waypoint, m.
    pub s: Vec<f64>,
}

impl Path {
    /// A path through `points` (consecutive duplicates are dropped).
    pub fn new(points: &[Vector2<f64>], name: &str) -> Result<Self, PathError> {
        let mut pts: Vec<Vector2<f64>> = Vec::with_capacity(points.len());
        for p in points {
            if pts.last().is_none_or(|l| (l - p).norm() > 1e-12) {
                pts.push(*p);
            }
        }
        if pts.len() < 2 {
            return Err(PathError::TooShort {
                path: name.to_string(),
                found: pts.len(),
            });
        }
        let mut s = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        s.push(0.0);
        for w in pts.windows(2) {
            acc += (w[1] - w[0]).norm();
            s.push(acc);
        }
        Ok(Self { points: pts, s })
    }

    /// The paper's W-shaped path (our reconstruction, see `W_PATH_WAYPOINTS`).
    pub fn w_path() -> Self {
        let pts: Vec<Vector2<f64>> = W_PATH_WAYPOINTS
            .iter()
            .map(|p| Vector2::new(p[0], p[1]))
            .collect();
        match Self::new(&pts, "W") {
            Ok(p) => p,
            Err(e) => unreachable!("the built-in W path has five distinct waypoints: {e}"),
        }
    }

    /// Parse `x,y` lines (metres). Blank lines and lines starting with `#` are skipped, and a
    /// first line `x,y` is taken as a header.
    pub fn from_csv_str(text: &str, name: &str) -> Result<Self, PathError> {
        let mut pts = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            if pts.is_empty() && line.replace(' ', "").eq_ignore_ascii_case("x,y") {
                continue;
            }
            let malformed = || PathError::Malformed {
                path: name.to_string(),
                line: i + 1,
                text: raw.to_string(),
            };
            let mut fields = line.split(',');
            let (Some(xs), Some(ys), None) = (fields.next(), fields.next(), fields.next()) else {
                return Err(malformed());
            };
            let x: f64 = xs.trim().parse().map_err(|_| malformed())?;
            let y: f64 = ys.trim().parse().map_err(|_| malformed())?;
            if !(x.is_finite() && y.is_finite()) {
                return Err(PathError::NonFinite {
                    path: name.to_string(),
                    line: i + 1,
                    text: raw.to_string(),
                });
            }
            pts.push(Vector2::new(x, y));
        }
        Self::new(&pts, name)
    }

    /// First waypoint, m.
    pub fn start(&self) -> Vector2<f64> {
        self.points[0]
    }

    /// Total length, m.
    pub fn length(&self) -> f64 {
        self.s.last().copied().unwrap_or(0.0)
    }

    /// Point and unit tangent at arc length `s` (clamped to the path).
    pub fn at(&self, s: f64) -> (Vector2<f64>, Vector2<f64>) {
        let s = s.clamp(0.0, self.length());
        let last = self.points.len() - 1;
        if s >= self.length() {
            let tangent =
                (self.points[last] - self.points[last - 1]) / (self.s[last] - self.s[last - 1]);
            return (self.points[last], tangent);
        }
        // Segment index: last waypoint whose arc length is <= s.
        let i = match self.s.binary_search_by(|v| v.total_cmp(&s)) {
            Ok(i) => i.min(self.points.len() - 2),
            Err(i) => i.saturating_sub(1).min(self.points.len() - 2),
        };
        let (a, b) = (self.points[i], self.points[i + 1]);
        let len = self.s[i + 1] - self.s[i];
        let t = if len > 0.0 {
            (s - self.s[i]) / len
        } else {
            0.0
        };
        (a + (b - a) * t, (b - a) / len)
    }

    /// Distance from `p` to the polyline, m.
    pub fn distance(&self, p: &Vector2<f64>) -> f64 {
        self.points
            .windows(2)
            .map(|w| {
                let (a, b) = (w[0], w[1]);
                let ab = b - a;
                let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                (a + ab * t - p).norm()
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Points every `step` metres along the path, both ends included.
    pub fn samples(&self, step: f64) -> Vec<Vector2<f64>> {
        let n = (self.length() / step).ceil().max(1.0) as usize;
        (0..=n)
            .map(|k| self.at(self.length() * k as f64 / n as f64).0)
            .collect()
    }
}

/// Waypoints of our W path, m, in the slave (task) frame.
///
/// The paper shows the W only in a figure; it asks for a path that covers most of the slave's
/// workspace, stays inside the 2-DoF master's, and runs along the major axis of the slave's
/// ellipsoid. We searched W shapes (centre, orientation, height, width) for the largest one
/// whose every point, with a 15 mm margin, is reachable by both the slave and the 2-DoF master
/// within their limits. The winner is an upright W 0.30 m tall and 0.22 m wide centred at
/// (0.50, -0.04) m; its strokes run at 80-100 deg, which is the direction of the slave's major
/// axis on the right part of that region (70-100 deg), where the slave ellipsoid is elongated;
/// near x = 0.5 m the slave ellipsoid is nearly round (axis ratio 1.1), so no direction is
/// preferred there. Length 0.98 m, so 49 s at the paper's 2 cm/s.
pub const W_PATH_WAYPOINTS: [[f64; 2]; 5] = [
    [0.39, 0.11],
    [0.445, -0.19],
    [0.50, -0.01],
    [0.555, -0.19],
    [0.61, 0.11],
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn w_path_geometry() {
        let p = Path::w_path();
        assert!((p.length() - 0.98).abs() < 0.01, "{}", p.length());
        let (a, _) = p.at(0.0);
        assert_eq!(a, Vector2::new(0.39, 0.11));
        let (b, _) = p.at(10.0);
        assert_eq!(b, Vector2::new(0.61, 0.11));
        for k in 0..100 {
            let (x, t) = p.at(p.length() * k as f64 / 99.0);
            assert!(p.distance(&x) < 1e-12);
            assert!((t.norm() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn csv_parsing_and_errors() {
        let p = Path::from_csv_str("x,y\n0.4, 0.1\n# comment\n\n0.5,0.1\n", "t").expect("valid");
        assert_eq!(p.points.len(), 2);
        assert!((p.length() - 0.1).abs() < 1e-12);
        assert!(matches!(
            Path::from_csv_str("0.4,0.1\n0.5\n", "t"),
            Err(PathError::Malformed { line: 2, .. })
        ));
        assert!(matches!(
            Path::from_csv_str("0.4,0.1\n0.5,abc\n", "t"),
            Err(PathError::Malformed { line: 2, .. })
        ));
        assert!(matches!(
            Path::from_csv_str("0.4,0.1\nNaN,0.2\n", "t"),
            Err(PathError::NonFinite { line: 2, .. })
        ));
        assert!(matches!(
            Path::from_csv_str("0.4,0.1\n0.4,0.1\n", "t"),
            Err(PathError::TooShort { found: 1, .. })
        ));
        assert!(matches!(
            Path::from_csv_str("0.4,0.1,3\n", "t"),
            Err(PathError::Malformed { line: 1, .. })
        ));
    }
}
