//! Oriented rectangles: the vehicles' true shapes, for the LiDAR and for collision checks.

/// An oriented rectangle (a vehicle): centre `(cx, cy)`, `heading` (rad) of its length axis,
/// `length` along the heading and `width` across it (both > 0). It is a closed set: its
/// boundary belongs to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    /// Centre x, m.
    pub cx: f64,
    /// Centre y, m.
    pub cy: f64,
    /// Heading of the length axis, rad.
    pub heading: f64,
    /// Length along the heading, m.
    pub length: f64,
    /// Width across the heading, m.
    pub width: f64,
}

impl Rect {
    /// The unit axes (along, across).
    fn axes(&self) -> [(f64, f64); 2] {
        let (s, c) = (libm::sin(self.heading), libm::cos(self.heading));
        [(c, s), (-s, c)]
    }

    /// Half-extent of the rectangle projected on a unit axis.
    fn radius_on(&self, axis: (f64, f64)) -> f64 {
        let [a, b] = self.axes();
        let half = (self.length / 2.0, self.width / 2.0);
        half.0 * (a.0 * axis.0 + a.1 * axis.1).abs() + half.1 * (b.0 * axis.0 + b.1 * axis.1).abs()
    }
}

/// Whether two oriented rectangles overlap (touching counts), by the separating-axis theorem.
pub fn rects_overlap(a: &Rect, b: &Rect) -> bool {
    let d = (b.cx - a.cx, b.cy - a.cy);
    a.axes().into_iter().chain(b.axes()).all(|axis| {
        let dist = (d.0 * axis.0 + d.1 * axis.1).abs();
        dist <= a.radius_on(axis) + b.radius_on(axis)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(cx: f64, cy: f64, heading: f64) -> Rect {
        Rect {
            cx,
            cy,
            heading,
            length: 5.0,
            width: 2.0,
        }
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn separating_axes() {
        let o = rect(0.0, 0.0, 0.0);
        assert!(rects_overlap(&o, &rect(4.9, 0.0, 0.0)));
        assert!(!rects_overlap(&o, &rect(5.1, 0.0, 0.0)));
        assert!(rects_overlap(&o, &rect(0.0, 1.99, 0.0)));
        assert!(!rects_overlap(&o, &rect(0.0, 2.01, 0.0)));
        // Rotated by 90°: its half-length 2.5 now lies along y.
        assert!(!rects_overlap(
            &o,
            &rect(0.0, 3.6, std::f64::consts::FRAC_PI_2)
        ));
        assert!(rects_overlap(
            &o,
            &rect(0.0, 3.4, std::f64::consts::FRAC_PI_2)
        ));
        // Diagonal corner-to-corner miss that the axis-aligned boxes would call a hit.
        let d = rect(4.2, 2.9, std::f64::consts::FRAC_PI_4);
        assert!(!rects_overlap(&o, &d));
    }
}
