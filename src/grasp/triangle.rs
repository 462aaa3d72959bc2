//! Grasp geometry: the oriented base-fixed triangle of a three-finger gripper (SPEC section 1),
//! the Cornell parallel-jaw rectangle, exact convex-polygon IoU and angle distances, and the
//! paper's correctness test (SPEC section 3).
//!
//! Coordinates are pixels of some image, x to the right, y down. Angles are radians,
//! counter-clockwise *as seen on screen* from the image +x axis, so the unit direction of an angle
//! `theta` is `(cos theta, -sin theta)` in image coordinates.

use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};

/// A point (or vector) in image pixel coordinates, x right, y down.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Column coordinate, to the right.
    pub x: f32,
    /// Row coordinate, downwards.
    pub y: f32,
}

impl Point {
    /// Builds a point from its coordinates.
    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }

    /// Euclidean distance to `other`.
    pub fn distance(self, other: Point) -> f32 {
        (self.x - other.x).hypot(self.y - other.y)
    }

    /// `self + s * v`.
    fn offset(self, v: Point, s: f32) -> Point {
        Point::new(self.x + s * v.x, self.y + s * v.y)
    }
}

/// Unit vector of direction `theta` on screen: `(cos theta, -sin theta)` in image coordinates.
pub fn direction(theta: f32) -> Point {
    Point::new(theta.cos(), -theta.sin())
}

/// Unit vector perpendicular to [`direction`]: `(sin theta, cos theta)`.
pub fn normal(theta: f32) -> Point {
    Point::new(theta.sin(), theta.cos())
}

/// Wraps an angle (radians) into `[0, 2*pi)`. Non-finite input is returned unchanged.
pub fn normalize_angle(theta: f32) -> f32 {
    let t = theta.rem_euclid(TAU);
    // rem_euclid can round up to exactly TAU for tiny negative inputs.
    if t >= TAU {
        0.0
    } else {
        t
    }
}

/// Distance between two directions on the circle, in `[0, pi]` (radians).
pub fn angle_distance(a: f32, b: f32) -> f32 {
    let d = normalize_angle(a - b);
    d.min(TAU - d)
}

/// Distance between two *axes* (directions modulo pi, as for a parallel-jaw rectangle whose two
/// jaws are interchangeable), in `[0, pi/2]` (radians).
pub fn axis_distance(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(PI);
    let d = if d >= PI { 0.0 } else { d };
    d.min(PI - d)
}

/// Signed shoelace area of a polygon (positive when its vertices run with increasing angle in
/// the (x, y) coordinate frame, which is clockwise on screen since y points down).
fn signed_area(poly: &[Point]) -> f64 {
    if poly.len() < 3 {
        return 0.0;
    }
    let mut twice = 0.0f64;
    for (i, p) in poly.iter().enumerate() {
        let q = poly[(i + 1) % poly.len()];
        twice += p.x as f64 * q.y as f64 - q.x as f64 * p.y as f64;
    }
    twice / 2.0
}

/// Area of a simple polygon (shoelace formula), either orientation.
pub fn polygon_area(poly: &[Point]) -> f32 {
    signed_area(poly).abs() as f32
}

/// A polygon in f64 with positive signed area, for clipping.
fn positively_oriented(poly: &[Point]) -> Vec<[f64; 2]> {
    let mut v: Vec<[f64; 2]> = poly.iter().map(|p| [p.x as f64, p.y as f64]).collect();
    if signed_area(poly) < 0.0 {
        v.reverse();
    }
    v
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Intersection of two convex polygons by Sutherland–Hodgman clipping. Either orientation is
/// accepted; the result has positive signed area (see [`polygon_area`]) or is empty.
pub fn convex_intersection(subject: &[Point], clip: &[Point]) -> Vec<Point> {
    if subject.len() < 3 || clip.len() < 3 {
        return Vec::new();
    }
    let clip = positively_oriented(clip);
    let mut out = positively_oriented(subject);
    for i in 0..clip.len() {
        if out.is_empty() {
            break;
        }
        let (a, b) = (clip[i], clip[(i + 1) % clip.len()]);
        let input = std::mem::take(&mut out);
        for (j, &p) in input.iter().enumerate() {
            let q = input[(j + 1) % input.len()];
            let (sp, sq) = (cross(a, b, p), cross(a, b, q));
            if sp >= 0.0 {
                out.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
    }
    out.into_iter().map(|[x, y]| Point::new(x as f32, y as f32)).collect()
}

/// Intersection over union of two convex polygons (exact, by clipping and shoelace areas), in
/// `[0, 1]`. Degenerate (zero-area) or non-finite input gives 0.
pub fn convex_iou(a: &[Point], b: &[Point]) -> f32 {
    let (area_a, area_b) = (signed_area(a).abs(), signed_area(b).abs());
    let inter = signed_area(&convex_intersection(a, b)).abs();
    let union = area_a + area_b - inter;
    let valid = union.is_finite() && inter.is_finite() && union > 0.0;
    if !valid {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0) as f32
}

/// A three-finger grasp: the oriented base-fixed triangle G = {x, y, theta, w, d} (SPEC section 1)
/// with the confidence the detector gave it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// Grasp point, column (pixels): midway between the single finger and the two-finger base.
    pub x: f32,
    /// Grasp point, row (pixels, y down).
    pub y: f32,
    /// Direction from the apex (single finger) towards the base, radians in `[0, 2*pi)`,
    /// counter-clockwise on screen from +x.
    pub theta: f32,
    /// Opening w: distance from the apex to the base line (pixels).
    pub width: f32,
    /// Base d: distance between the two fingers of the base (pixels).
    pub base: f32,
    /// Detector confidence in `[0, 1]` (1 for a ground-truth label).
    pub confidence: f32,
}

impl Grasp {
    /// Builds a grasp, normalising `theta` into `[0, 2*pi)`.
    pub fn new(x: f32, y: f32, theta: f32, width: f32, base: f32, confidence: f32) -> Self {
        Self { x, y, theta: normalize_angle(theta), width, base, confidence }
    }

    /// The grasp point (x, y).
    pub fn center(&self) -> Point {
        Point::new(self.x, self.y)
    }

    /// Unit vector u from the apex towards the base: `(cos theta, -sin theta)`.
    pub fn direction(&self) -> Point {
        direction(self.theta)
    }

    /// Unit vector n along the base: `(sin theta, cos theta)`.
    pub fn normal(&self) -> Point {
        normal(self.theta)
    }

    /// The single finger: `(x, y) - (w/2) u`.
    pub fn apex(&self) -> Point {
        self.center().offset(self.direction(), -self.width / 2.0)
    }

    /// Midpoint of the base: `(x, y) + (w/2) u`.
    pub fn base_midpoint(&self) -> Point {
        self.center().offset(self.direction(), self.width / 2.0)
    }

    /// The two base fingers, `m + (d/2) n` then `m - (d/2) n`.
    pub fn fingers(&self) -> [Point; 2] {
        let (m, n) = (self.base_midpoint(), self.normal());
        [m.offset(n, self.base / 2.0), m.offset(n, -self.base / 2.0)]
    }

    /// The triangle: apex, then the two fingers as in [`Grasp::fingers`].
    pub fn vertices(&self) -> [Point; 3] {
        let [f1, f2] = self.fingers();
        [self.apex(), f1, f2]
    }

    /// Area of the triangle, `w * d / 2`.
    pub fn area(&self) -> f32 {
        (self.width * self.base / 2.0).abs()
    }

    /// Exact IoU of the two triangles.
    pub fn iou(&self, other: &Grasp) -> f32 {
        convex_iou(&self.vertices(), &other.vertices())
    }

    /// Whether this grasp matches the label `truth` by the paper's triangle metric: angle
    /// distance on the circle under `criteria.max_angle` and triangle IoU over `criteria.min_iou`.
    pub fn matches(&self, truth: &Grasp, criteria: &MatchCriteria) -> bool {
        angle_distance(self.theta, truth.theta) < criteria.max_angle
            && self.iou(truth) > criteria.min_iou
    }

    /// Whether this grasp matches at least one of `truths` (see [`Grasp::matches`]). A Cornell
    /// rectangle label contributes both its triangles ([`GraspRectangle::to_triangles`]).
    pub fn matches_any(&self, truths: &[Grasp], criteria: &MatchCriteria) -> bool {
        truths.iter().any(|t| self.matches(t, criteria))
    }
}

/// Thresholds of a correct detection (SPEC section 3): angle difference under `max_angle` and
/// IoU over `min_iou`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MatchCriteria {
    /// Largest angle difference that still matches, radians (exclusive). Default 30 degrees.
    pub max_angle: f32,
    /// IoU a match must exceed. Default 0.25.
    pub min_iou: f32,
}

impl Default for MatchCriteria {
    fn default() -> Self {
        Self { max_angle: 30f32.to_radians(), min_iou: 0.25 }
    }
}

/// A Cornell parallel-jaw grasp rectangle.
///
/// Corners in Cornell order p1..p4: the edge p1->p2 runs along the jaws' travel direction
/// `t = direction(theta)` and is `opening` long; the edge p2->p3 is a jaw plate, `jaw` long.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspRectangle {
    /// Centre, column (pixels).
    pub x: f32,
    /// Centre, row (pixels, y down).
    pub y: f32,
    /// Jaw travel direction (edge p1->p2), radians counter-clockwise on screen. Only its value
    /// modulo pi is meaningful; it is kept as given.
    pub theta: f32,
    /// Gripper opening: length of the edge p1->p2 (pixels).
    pub opening: f32,
    /// Jaw size: length of the edge p2->p3 (pixels).
    pub jaw: f32,
}

impl GraspRectangle {
    /// The rectangle of four corners in Cornell order (p1->p2 the jaw travel, p2->p3 a jaw).
    /// The corners are assumed to form a rectangle; the centre is their mean.
    pub fn from_corners(c: [Point; 4]) -> Self {
        let x = c.iter().map(|p| p.x).sum::<f32>() / 4.0;
        let y = c.iter().map(|p| p.y).sum::<f32>() / 4.0;
        let theta = (-(c[1].y - c[0].y)).atan2(c[1].x - c[0].x);
        Self { x, y, theta, opening: c[0].distance(c[1]), jaw: c[1].distance(c[2]) }
    }

    /// The corners p1..p4: `c -+ (L/2) t -+ (J/2) n` with `t = direction(theta)`,
    /// `n = normal(theta)`: p1 = c - L/2 t - J/2 n, p2 = c + L/2 t - J/2 n,
    /// p3 = c + L/2 t + J/2 n, p4 = c - L/2 t + J/2 n.
    pub fn corners(&self) -> [Point; 4] {
        let (c, t, n) = (Point::new(self.x, self.y), direction(self.theta), normal(self.theta));
        let (hl, hj) = (self.opening / 2.0, self.jaw / 2.0);
        [
            c.offset(t, -hl).offset(n, -hj),
            c.offset(t, hl).offset(n, -hj),
            c.offset(t, hl).offset(n, hj),
            c.offset(t, -hl).offset(n, hj),
        ]
    }

    /// Exact IoU of the two rectangles.
    pub fn iou(&self, other: &GraspRectangle) -> f32 {
        convex_iou(&self.corners(), &other.corners())
    }

    /// The standard rectangle metric: axis distance (mod pi) under `criteria.max_angle` and
    /// rectangle IoU over `criteria.min_iou`.
    pub fn matches(&self, truth: &GraspRectangle, criteria: &MatchCriteria) -> bool {
        axis_distance(self.theta, truth.theta) < criteria.max_angle
            && self.iou(truth) > criteria.min_iou
    }

    /// The two three-finger grasps this rectangle stands for (SPEC section 1): centre (x, y),
    /// opening w = `opening`, the given `base` d, theta = this rectangle's angle and that plus pi
    /// (both normalised), confidence 1.
    pub fn to_triangles(&self, base: f32) -> [Grasp; 2] {
        let g = |theta| Grasp::new(self.x, self.y, theta, self.opening, base, 1.0);
        [g(self.theta), g(self.theta + PI)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    fn assert_point(p: Point, x: f32, y: f32) {
        assert!(close(p.x, x, 1e-4) && close(p.y, y, 1e-4), "{p:?} != ({x}, {y})");
    }

    fn square(x0: f32, y0: f32, side: f32) -> Vec<Point> {
        vec![
            Point::new(x0, y0),
            Point::new(x0 + side, y0),
            Point::new(x0 + side, y0 + side),
            Point::new(x0, y0 + side),
        ]
    }

    #[test]
    fn vertices_theta_zero_points_right() {
        let g = Grasp::new(10.0, 20.0, 0.0, 8.0, 6.0, 1.0);
        let [apex, f1, f2] = g.vertices();
        assert_point(apex, 6.0, 20.0);
        assert_point(g.base_midpoint(), 14.0, 20.0);
        // n = (0, 1): the first finger is below (y down) the base midpoint.
        assert_point(f1, 14.0, 23.0);
        assert_point(f2, 14.0, 17.0);
        assert!(close(g.area(), 24.0, 1e-5));
        assert!(close(polygon_area(&g.vertices()), 24.0, 1e-4));
    }

    #[test]
    fn vertices_theta_quarter_turn_points_up_on_screen() {
        // theta = pi/2, counter-clockwise on screen: the base is above the apex (smaller y).
        let g = Grasp::new(0.0, 0.0, PI / 2.0, 10.0, 4.0, 1.0);
        assert_point(g.direction(), 0.0, -1.0);
        assert_point(g.normal(), 1.0, 0.0);
        assert_point(g.apex(), 0.0, 5.0);
        assert_point(g.base_midpoint(), 0.0, -5.0);
        let [f1, f2] = g.fingers();
        assert_point(f1, 2.0, -5.0);
        assert_point(f2, -2.0, -5.0);
    }

    #[test]
    fn vertices_theta_pi_mirrors_theta_zero() {
        let a = Grasp::new(3.0, 4.0, 0.0, 6.0, 2.0, 1.0);
        let b = Grasp::new(3.0, 4.0, PI, 6.0, 2.0, 1.0);
        assert_point(b.apex(), a.base_midpoint().x, a.base_midpoint().y);
        assert_point(b.base_midpoint(), a.apex().x, a.apex().y);
    }

    #[test]
    fn new_normalises_theta() {
        assert!(close(Grasp::new(0.0, 0.0, -PI / 2.0, 1.0, 1.0, 1.0).theta, 1.5 * PI, 1e-6));
        assert!(close(Grasp::new(0.0, 0.0, 5.0 * PI, 1.0, 1.0, 1.0).theta, PI, 1e-5));
        let t = Grasp::new(0.0, 0.0, -1e-9, 1.0, 1.0, 1.0).theta;
        assert!((0.0..TAU).contains(&t), "{t}");
        assert!(close(normalize_angle(TAU), 0.0, 1e-6));
    }

    #[test]
    fn iou_identical_is_one() {
        let g = Grasp::new(50.0, 40.0, 1.1, 30.0, 20.0, 0.9);
        assert!(close(g.iou(&g), 1.0, 1e-5));
        assert!(close(convex_iou(&square(0.0, 0.0, 3.0), &square(0.0, 0.0, 3.0)), 1.0, 1e-6));
    }

    #[test]
    fn iou_disjoint_is_zero() {
        let a = Grasp::new(0.0, 0.0, 0.3, 10.0, 10.0, 1.0);
        let b = Grasp::new(100.0, 0.0, 0.3, 10.0, 10.0, 1.0);
        assert_eq!(a.iou(&b), 0.0);
        // Touching along an edge only: zero area.
        assert!(convex_iou(&square(0.0, 0.0, 1.0), &square(1.0, 0.0, 1.0)) < 1e-6);
    }

    #[test]
    fn iou_hand_computed_squares() {
        // Two 2x2 squares offset by (1, 1): intersection 1, union 7.
        let iou = convex_iou(&square(0.0, 0.0, 2.0), &square(1.0, 1.0, 2.0));
        assert!(close(iou, 1.0 / 7.0, 1e-6), "{iou}");
    }

    #[test]
    fn iou_hand_computed_triangles() {
        // theta = 0, w = 4, d = 4 at (0, 0): apex (-2, 0), fingers (2, 2), (2, -2); area 8.
        // Shifted by +2 in x: apex (0, 0), fingers (4, +-2). Intersection: the triangle
        // (0,0), (2,1), (2,-1), area 2. IoU = 2 / (8 + 8 - 2) = 1/7.
        let a = Grasp::new(0.0, 0.0, 0.0, 4.0, 4.0, 1.0);
        let b = Grasp::new(2.0, 0.0, 0.0, 4.0, 4.0, 1.0);
        let inter = convex_intersection(&a.vertices(), &b.vertices());
        assert!(close(polygon_area(&inter), 2.0, 1e-5));
        assert!(close(a.iou(&b), 1.0 / 7.0, 1e-6), "{}", a.iou(&b));
        // Opposite orientations at the same centre: the two triangles form a bowtie-like overlap.
        // a: apex (-2,0), base x=2; c: apex (2,0), base x=-2. Intersection is the rhombus
        // (-2,0)...: both triangles contain the points with |y| <= (x+2)/2 and |y| <= (2-x)/2,
        // a rhombus with diagonals 4 and 2: area 4. IoU = 4 / (16 - 4) = 1/3.
        let c = Grasp::new(0.0, 0.0, PI, 4.0, 4.0, 1.0);
        assert!(close(a.iou(&c), 1.0 / 3.0, 1e-5), "{}", a.iou(&c));
    }

    #[test]
    fn iou_contained_is_area_ratio() {
        let big = Grasp::new(0.0, 0.0, 0.7, 20.0, 20.0, 1.0);
        let small = Grasp::new(0.0, 0.0, 0.7, 10.0, 10.0, 1.0);
        // Halving w and d scales the vertices by 1/2 about (x, y), an interior point: the small
        // triangle lies inside the big one, so IoU = area ratio = 1/4.
        assert!(close(big.iou(&small), 0.25, 1e-5), "{}", big.iou(&small));
    }

    #[test]
    fn iou_is_rotation_and_orientation_invariant() {
        let a = Grasp::new(0.0, 0.0, 0.2, 30.0, 18.0, 1.0);
        let b = Grasp::new(4.0, -3.0, 0.5, 25.0, 18.0, 1.0);
        let base = a.iou(&b);
        assert!(base > 0.1 && base < 0.99, "{base}");
        for k in 1..8 {
            let phi = k as f32 * 0.7;
            let rot = |g: &Grasp| {
                let (c, s) = (phi.cos(), phi.sin());
                // Rotation by phi counter-clockwise on screen (y down).
                let (x, y) = (c * g.x + s * g.y, -s * g.x + c * g.y);
                Grasp::new(x, y, g.theta + phi, g.width, g.base, 1.0)
            };
            let (ra, rb) = (rot(&a), rot(&b));
            assert!(close(ra.iou(&rb), base, 1e-4), "phi {phi}: {} vs {base}", ra.iou(&rb));
            // Check the rotation is consistent with vertices: the rotated apex is the apex rotated.
            let (c, s) = (phi.cos(), phi.sin());
            let ap = a.apex();
            assert_point(ra.apex(), c * ap.x + s * ap.y, -s * ap.x + c * ap.y);
        }
        // Reversing the vertex order of one polygon changes nothing.
        let mut rev = b.vertices().to_vec();
        rev.reverse();
        assert!(close(convex_iou(&a.vertices(), &rev), base, 1e-6));
        assert!(close(b.iou(&a), base, 1e-6));
    }

    #[test]
    fn iou_degenerate_and_non_finite_is_zero() {
        let flat = Grasp::new(0.0, 0.0, 0.0, 10.0, 0.0, 1.0);
        assert_eq!(flat.iou(&flat), 0.0);
        let nan = Grasp::new(f32::NAN, 0.0, 0.0, 10.0, 5.0, 1.0);
        let g = Grasp::new(0.0, 0.0, 0.0, 10.0, 5.0, 1.0);
        assert_eq!(nan.iou(&g), 0.0);
        assert_eq!(convex_iou(&[], &g.vertices()), 0.0);
    }

    #[test]
    fn angle_distance_wraps() {
        assert!(close(angle_distance(0.1, TAU - 0.1), 0.2, 1e-5));
        assert!(close(angle_distance(TAU - 0.1, 0.1), 0.2, 1e-5));
        assert!(close(angle_distance(0.0, PI), PI, 1e-6));
        assert!(close(angle_distance(1.0, 1.0 + 4.0 * TAU), 0.0, 1e-4));
        assert!(close(angle_distance(-0.5, 0.5), 1.0, 1e-6));
        assert!(close(angle_distance(3.0 * PI / 2.0, PI / 4.0), 3.0 * PI / 4.0, 1e-5));
    }

    #[test]
    fn axis_distance_is_mod_pi() {
        assert!(close(axis_distance(0.0, PI), 0.0, 1e-6));
        assert!(close(axis_distance(0.1, PI - 0.1), 0.2, 1e-5));
        assert!(close(axis_distance(0.0, PI / 2.0), PI / 2.0, 1e-6));
        assert!(close(axis_distance(-PI / 2.0 + 0.05, PI / 2.0 - 0.05), 0.1, 1e-5));
        assert!(close(axis_distance(0.3, 0.3 + 3.0 * PI), 0.0, 1e-4));
    }

    #[test]
    fn match_criteria_triangle_metric() {
        let truth = Grasp::new(50.0, 50.0, 0.1, 40.0, 20.0, 1.0);
        let crit = MatchCriteria::default();
        // 25 degrees off across the wrap-around, same place: matches.
        let near = Grasp::new(50.0, 50.0, 0.1 - 25f32.to_radians(), 40.0, 20.0, 0.5);
        assert!(near.theta > PI);
        assert!(near.matches(&truth, &crit));
        // 35 degrees off: no.
        let off = Grasp::new(50.0, 50.0, 0.1 + 35f32.to_radians(), 40.0, 20.0, 0.5);
        assert!(!off.matches(&truth, &crit));
        // Same angle, too far: no.
        let far = Grasp::new(90.0, 50.0, 0.1, 40.0, 20.0, 0.5);
        assert!(!far.matches(&truth, &crit));
        // Flipped by pi: does not match the triangle alone, but does match a rectangle's pair.
        let flipped = Grasp::new(50.0, 50.0, 0.1 + PI, 40.0, 20.0, 0.5);
        assert!(!flipped.matches(&truth, &crit));
        let rect = GraspRectangle { x: 50.0, y: 50.0, theta: 0.1, opening: 40.0, jaw: 15.0 };
        assert!(flipped.matches_any(&rect.to_triangles(20.0), &crit));
        assert!(!far.matches_any(&rect.to_triangles(20.0), &crit));
    }

    #[test]
    fn rectangle_corners_and_round_trip() {
        let r = GraspRectangle { x: 10.0, y: 10.0, theta: 0.0, opening: 8.0, jaw: 4.0 };
        let c = r.corners();
        assert_point(c[0], 6.0, 8.0);
        assert_point(c[1], 14.0, 8.0);
        assert_point(c[2], 14.0, 12.0);
        assert_point(c[3], 6.0, 12.0);
        assert!(close(polygon_area(&c), 32.0, 1e-4));

        let r = GraspRectangle { x: 100.0, y: 80.0, theta: 2.0, opening: 30.0, jaw: 12.0 };
        let back = GraspRectangle::from_corners(r.corners());
        assert!(close(back.x, 100.0, 1e-4) && close(back.y, 80.0, 1e-4));
        assert!(close(back.opening, 30.0, 1e-4) && close(back.jaw, 12.0, 1e-4));
        assert!(close(angle_distance(back.theta, 2.0), 0.0, 1e-5));
    }

    #[test]
    fn rectangle_from_cornell_corners_screen_angle() {
        // p1->p2 goes up-right on screen at 45 degrees: dy negative.
        let c = [
            Point::new(0.0, 0.0),
            Point::new(10.0, -10.0),
            Point::new(12.0, -8.0),
            Point::new(2.0, 2.0),
        ];
        let r = GraspRectangle::from_corners(c);
        assert!(close(r.theta, PI / 4.0, 1e-6));
        assert!(close(r.opening, 200f32.sqrt(), 1e-4));
        assert!(close(r.jaw, 8f32.sqrt(), 1e-4));
    }

    #[test]
    fn rectangle_metric_is_symmetric_mod_pi() {
        let crit = MatchCriteria::default();
        let a = GraspRectangle { x: 0.0, y: 0.0, theta: 0.05, opening: 40.0, jaw: 20.0 };
        let b = GraspRectangle { theta: PI - 0.05, ..a };
        assert!(a.iou(&b) > 0.8, "{}", a.iou(&b));
        assert!(a.matches(&b, &crit));
        let c = GraspRectangle { theta: PI / 2.0, ..a };
        assert!(!a.matches(&c, &crit));
        // Rotating a rectangle by pi gives the same rectangle.
        let d = GraspRectangle { theta: a.theta + PI, ..a };
        assert!(close(a.iou(&d), 1.0, 1e-5));
    }

    #[test]
    fn rectangle_to_triangles() {
        let r = GraspRectangle { x: 5.0, y: 6.0, theta: -PI / 2.0, opening: 12.0, jaw: 3.0 };
        let [t0, t1] = r.to_triangles(7.0);
        assert!(close(t0.theta, 1.5 * PI, 1e-5));
        assert!(close(t1.theta, PI / 2.0, 1e-5));
        for t in [t0, t1] {
            assert_eq!((t.x, t.y, t.width, t.base, t.confidence), (5.0, 6.0, 12.0, 7.0, 1.0));
        }
        // The apex of one is the base midpoint of the other, and both lie on the jaws' line,
        // i.e. the rectangle's jaw edges' midpoints.
        assert_point(t0.apex(), t1.base_midpoint().x, t1.base_midpoint().y);
        let c = r.corners();
        let mid12 = Point::new((c[1].x + c[2].x) / 2.0, (c[1].y + c[2].y) / 2.0);
        assert_point(t0.base_midpoint(), mid12.x, mid12.y);
    }
}
