//! Drawing grasps on an image for people debugging a cell: anti-aliased triangle edges, a dot on
//! the apex (the single finger) and smaller dots on the two base fingers, coloured by rank or by
//! confidence. Best grasps are drawn last, on top.
//!
//! With depth ([`draw_checked`]), a grasp that fails a gripper check is drawn dashed in
//! [`INFEASIBLE_COLOUR`] with the letters of its failed checks beside its apex, and a legend of
//! those letters ([`CHECK_LEGEND`]) in the top-left corner. Without depth the drawing is exactly
//! [`draw_grasps`]'s.

use super::glyphs::{draw_text, fill, text_size};
use super::spatial::Feasibility;
use super::triangle::{Grasp, Point};
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

/// How grasps are coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ColourBy {
    /// By position in the list: [`RANK_PALETTE`] in order (the first grasp green), repeating.
    Rank,
    /// By confidence: red (0) through yellow (0.5) to green (1).
    Confidence,
}

/// Colours of the grasps by rank, best first.
pub const RANK_PALETTE: [Rgb<u8>; 6] = [
    Rgb([0, 220, 0]),
    Rgb([255, 200, 0]),
    Rgb([0, 160, 255]),
    Rgb([255, 0, 200]),
    Rgb([255, 90, 0]),
    Rgb([150, 90, 255]),
];

/// Look of the overlay.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OverlayStyle {
    /// Edge thickness, pixels.
    pub line_width: f32,
    /// Radius of the apex dot, pixels; the finger dots are 0.7 of it.
    pub dot_radius: f32,
    /// How grasps are coloured.
    pub colour_by: ColourBy,
    /// Opacity of the drawing, in `[0, 1]`.
    pub opacity: f32,
}

impl Default for OverlayStyle {
    fn default() -> Self {
        Self { line_width: 2.0, dot_radius: 3.5, colour_by: ColourBy::Rank, opacity: 1.0 }
    }
}

/// The colour of the grasp of rank `rank` (0 = best) with `confidence`, under `by`.
pub fn grasp_colour(by: ColourBy, rank: usize, confidence: f32) -> Rgb<u8> {
    match by {
        ColourBy::Rank => RANK_PALETTE[rank % RANK_PALETTE.len()],
        ColourBy::Confidence => {
            let c = if confidence.is_nan() { 0.0 } else { confidence.clamp(0.0, 1.0) };
            let (r, g) = if c < 0.5 { (1.0, 2.0 * c) } else { (2.0 * (1.0 - c), 1.0) };
            Rgb([(r * 255.0).round() as u8, (g * 210.0).round() as u8, 0])
        }
    }
}

/// Draws `grasps` (in `img`'s pixel coordinates, best first) on `img`. Parts outside the image
/// are clipped; grasps with non-finite geometry are skipped.
pub fn draw_grasps(img: &mut RgbImage, grasps: &[Grasp], style: &OverlayStyle) {
    for (rank, g) in grasps.iter().enumerate().rev() {
        let colour = grasp_colour(style.colour_by, rank, g.confidence);
        draw_grasp(img, g, colour, style);
    }
}

/// Draws one grasp in `colour`.
pub fn draw_grasp(img: &mut RgbImage, g: &Grasp, colour: Rgb<u8>, style: &OverlayStyle) {
    let v = g.vertices();
    if v.iter().any(|p| !p.x.is_finite() || !p.y.is_finite()) {
        return;
    }
    let half = style.line_width.max(0.0) / 2.0;
    for i in 0..3 {
        let (a, b) = (v[i], v[(i + 1) % 3]);
        stamp(img, colour, style.opacity, bounds(&[a, b], half), |p| {
            distance_to_segment(p, a, b) - half
        });
    }
    let r = style.dot_radius.max(0.0);
    for (centre, radius) in [(v[0], r), (v[1], 0.7 * r), (v[2], 0.7 * r)] {
        stamp(img, colour, style.opacity, bounds(&[centre], radius), |p| {
            p.distance(centre) - radius
        });
    }
}

/// Colour of a grasp that fails a gripper check (drawn dashed).
pub const INFEASIBLE_COLOUR: Rgb<u8> = Rgb([255, 40, 40]);

/// Background of the labels and the legend.
const LABEL_BACKGROUND: Rgb<u8> = Rgb([0, 0, 0]);

/// The letter drawn for each gripper check a grasp fails, and what it means (the legend).
pub const CHECK_LEGEND: [(char, &str); 4] = [
    ('D', "no valid depth"),
    ('U', "depth unreliable"),
    ('O', "opening out of range"),
    ('C', "finger collision"),
];

/// The letters of the checks `f` fails, in [`CHECK_LEGEND`]'s order ("" when it passes them all).
pub fn check_letters(f: &Feasibility) -> String {
    let failed = [f.no_valid_depth, f.depth_unreliable, f.opening_out_of_range, f.finger_collision];
    CHECK_LEGEND.iter().zip(failed).filter(|(_, bad)| *bad).map(|((c, _), _)| *c).collect()
}

/// Draws `grasps` like [`draw_grasps`] and, where `checks` (one per grasp, in order: the
/// gripper checks of a detection with depth) says a grasp fails one, that grasp dashed in
/// [`INFEASIBLE_COLOUR`] with its [`check_letters`] beside the apex, and the legend. With
/// `checks` `None` (no depth) this is [`draw_grasps`], pixel for pixel.
pub fn draw_checked(
    img: &mut RgbImage,
    grasps: &[Grasp],
    checks: Option<&[Feasibility]>,
    style: &OverlayStyle,
) {
    let Some(checks) = checks else {
        draw_grasps(img, grasps, style);
        return;
    };
    let failed = |rank: usize| checks.get(rank).filter(|f| f.any());
    for (rank, g) in grasps.iter().enumerate().rev() {
        match failed(rank) {
            Some(_) => draw_dashed_grasp(img, g, INFEASIBLE_COLOUR, style),
            None => draw_grasp(img, g, grasp_colour(style.colour_by, rank, g.confidence), style),
        }
    }
    let scale = text_scale(img);
    let mut any = false;
    for (rank, g) in grasps.iter().enumerate() {
        let Some(f) = failed(rank) else { continue };
        any = true;
        let apex = g.apex();
        if apex.x.is_finite() && apex.y.is_finite() {
            let offset = (style.dot_radius + 3.0) as i64;
            label(img, &check_letters(f), apex.x as i64 + offset, apex.y as i64 + offset, scale);
        }
    }
    if any {
        let lines: Vec<String> = std::iter::once("dashed: fails a check".to_string())
            .chain(CHECK_LEGEND.iter().map(|(c, what)| format!("{c}: {what}")))
            .collect();
        let line_height = i64::from(text_size("X", scale).1 + 2 * scale);
        for (i, line) in lines.iter().enumerate() {
            label(img, line, 4, 4 + i as i64 * line_height, scale);
        }
    }
}

/// Font pixels of the labels: 1 up to 320-pixel images, then one more per 240 pixels.
fn text_scale(img: &RgbImage) -> u32 {
    (img.width().min(img.height()) / 240).max(1)
}

/// `text` in [`INFEASIBLE_COLOUR`] on a black box whose top-left corner is `(x, y)`.
fn label(img: &mut RgbImage, text: &str, x: i64, y: i64, scale: u32) {
    let (w, h) = text_size(text, scale);
    let pad = i64::from(scale);
    fill(img, [x, y, x + i64::from(w) + 2 * pad, y + i64::from(h) + 2 * pad], LABEL_BACKGROUND);
    draw_text(img, text, x + pad, y + pad, scale, INFEASIBLE_COLOUR);
}

/// Draws one grasp in `colour` with dashed edges (dashes 4 line widths long, gaps 2.5).
pub fn draw_dashed_grasp(img: &mut RgbImage, g: &Grasp, colour: Rgb<u8>, style: &OverlayStyle) {
    let v = g.vertices();
    if v.iter().any(|p| !p.x.is_finite() || !p.y.is_finite()) {
        return;
    }
    let half = style.line_width.max(0.0) / 2.0;
    let (dash, gap) = ((4.0 * style.line_width).max(2.0), (2.5 * style.line_width).max(1.5));
    for i in 0..3 {
        let (a, b) = (v[i], v[(i + 1) % 3]);
        let length = a.distance(b);
        let along = |t: f32| {
            let s = if length > 0.0 { t / length } else { 0.0 };
            Point::new(a.x + s * (b.x - a.x), a.y + s * (b.y - a.y))
        };
        // Only the dashes of the part of the edge near the image (a huge triangle would make
        // millions), in the phase they have from the edge's start.
        let margin = half + 2.0;
        let box_ = [-margin, img.width() as f32 + margin, -margin, img.height() as f32 + margin];
        let Some((t0, t1)) = clip_segment(a, b, box_) else { continue };
        let period = dash + gap;
        let mut t = (t0 * length / period).floor() * period;
        while t < t1 * length {
            let (p, q) = (along(t), along((t + dash).min(length)));
            stamp(img, colour, style.opacity, bounds(&[p, q], half), |x| {
                distance_to_segment(x, p, q) - half
            });
            t += period;
        }
    }
    let r = style.dot_radius.max(0.0);
    for (centre, radius) in [(v[0], r), (v[1], 0.7 * r), (v[2], 0.7 * r)] {
        stamp(img, colour, style.opacity, bounds(&[centre], radius), |p| {
            p.distance(centre) - radius
        });
    }
}

/// The parameter range `[t0, t1]` in `[0, 1]` of the segment `a b` inside the box
/// `[x0, x1, y0, y1]` (Liang-Barsky), `None` when it misses it.
fn clip_segment(a: Point, b: Point, [x0, x1, y0, y1]: [f32; 4]) -> Option<(f32, f32)> {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for (p, q) in [(-dx, a.x - x0), (dx, x1 - a.x), (-dy, a.y - y0), (dy, y1 - a.y)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

/// Pixel bounding box `[x0, x1) x [y0, y1)` of `points` grown by `margin` (+1 for the
/// anti-aliased fringe), clipped to no image yet (see [`stamp`]).
fn bounds(points: &[Point], margin: f32) -> [f32; 4] {
    let m = margin + 1.0;
    let fold = |f: fn(f32, f32) -> f32, init: f32, pick: fn(&Point) -> f32| {
        points.iter().map(pick).fold(init, f)
    };
    [
        fold(f32::min, f32::INFINITY, |p| p.x) - m,
        fold(f32::max, f32::NEG_INFINITY, |p| p.x) + m,
        fold(f32::min, f32::INFINITY, |p| p.y) - m,
        fold(f32::max, f32::NEG_INFINITY, |p| p.y) + m,
    ]
}

/// Blends `colour` into every pixel of the box whose centre has signed distance `sd(p) <= 0.5`
/// from the shape (negative inside), with coverage `clamp(0.5 - sd, 0, 1)` (a one-pixel
/// anti-aliased edge) times `opacity`.
fn stamp(
    img: &mut RgbImage,
    colour: Rgb<u8>,
    opacity: f32,
    bbox: [f32; 4],
    sd: impl Fn(Point) -> f32,
) {
    let (w, h) = (img.width() as f32, img.height() as f32);
    let x0 = bbox[0].floor().clamp(0.0, w) as u32;
    let x1 = bbox[1].ceil().clamp(0.0, w) as u32;
    let y0 = bbox[2].floor().clamp(0.0, h) as u32;
    let y1 = bbox[3].ceil().clamp(0.0, h) as u32;
    let opacity = opacity.clamp(0.0, 1.0);
    for y in y0..y1 {
        for x in x0..x1 {
            let coverage = (0.5 - sd(Point::new(x as f32, y as f32))).clamp(0.0, 1.0) * opacity;
            if coverage > 0.0 {
                let px = img.get_pixel_mut(x, y);
                for c in 0..3 {
                    let mixed = px.0[c] as f32 * (1.0 - coverage) + colour.0[c] as f32 * coverage;
                    px.0[c] = mixed.round() as u8;
                }
            }
        }
    }
}

/// Distance from `p` to the segment `a b`.
fn distance_to_segment(p: Point, a: Point, b: Point) -> f32 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(Point::new(a.x + t * dx, a.y + t * dy))
}

#[cfg(test)]
mod tests {
    use super::*;

    const BG: Rgb<u8> = Rgb([10, 10, 10]);

    fn canvas() -> RgbImage {
        RgbImage::from_pixel(100, 80, BG)
    }

    #[test]
    fn edges_and_dots_drawn_far_pixels_untouched() {
        let mut img = canvas();
        // theta = 0: apex (30, 40), fingers (50, 50) and (50, 30).
        let g = Grasp::new(40.0, 40.0, 0.0, 20.0, 20.0, 0.9);
        draw_grasps(&mut img, &[g], &OverlayStyle::default());
        let green = RANK_PALETTE[0];
        // On the base edge x = 50 between the fingers, and at the midpoints of the other edges.
        assert_eq!(*img.get_pixel(50, 40), green);
        assert_eq!(*img.get_pixel(40, 45), green);
        assert_eq!(*img.get_pixel(40, 35), green);
        // Dots at the apex and fingers.
        for (x, y) in [(30, 40), (50, 50), (50, 30), (28, 40)] {
            assert_eq!(*img.get_pixel(x, y), green, "({x}, {y})");
        }
        // Inside the triangle, away from the edges, and far away: untouched.
        for (x, y) in [(44, 40), (0, 0), (99, 79), (80, 40), (40, 10), (20, 40)] {
            assert_eq!(*img.get_pixel(x, y), BG, "({x}, {y})");
        }
    }

    #[test]
    fn edge_is_anti_aliased() {
        let mut img = canvas();
        // Base edge exactly on x = 60.5, between pixel columns 60 and 61: both half-covered.
        let g = Grasp::new(50.5, 40.0, 0.0, 20.0, 40.0, 0.9);
        let style = OverlayStyle { line_width: 1.0, dot_radius: 0.0, ..OverlayStyle::default() };
        draw_grasp(&mut img, &g, Rgb([210, 210, 210]), &style);
        let (a, b) = (img.get_pixel(60, 40).0[0], img.get_pixel(61, 40).0[0]);
        assert_eq!(a, b);
        assert!(a > BG.0[0] && a < 210, "{a}");
        assert_eq!(img.get_pixel(63, 40).0[0], BG.0[0]);
    }

    #[test]
    fn best_grasp_on_top_and_colours() {
        let mut img = canvas();
        let a = Grasp::new(40.0, 40.0, 0.0, 20.0, 20.0, 0.9);
        let b = Grasp { confidence: 0.5, ..a };
        draw_grasps(&mut img, &[a, b], &OverlayStyle::default());
        assert_eq!(*img.get_pixel(50, 40), RANK_PALETTE[0]);
        assert_eq!(grasp_colour(ColourBy::Rank, 7, 0.0), RANK_PALETTE[1]);
        assert_eq!(grasp_colour(ColourBy::Confidence, 0, 1.0), Rgb([0, 210, 0]));
        assert_eq!(grasp_colour(ColourBy::Confidence, 0, 0.0), Rgb([255, 0, 0]));
        assert_eq!(grasp_colour(ColourBy::Confidence, 0, 0.5), Rgb([255, 210, 0]));
        assert_eq!(grasp_colour(ColourBy::Confidence, 0, f32::NAN), Rgb([255, 0, 0]));
        let mut by_conf = canvas();
        let style = OverlayStyle { colour_by: ColourBy::Confidence, ..OverlayStyle::default() };
        draw_grasps(&mut by_conf, &[b], &style);
        assert_eq!(*by_conf.get_pixel(50, 40), grasp_colour(ColourBy::Confidence, 0, 0.5));
    }

    #[test]
    fn opacity_blends() {
        let mut img = RgbImage::from_pixel(40, 40, Rgb([0, 0, 0]));
        let g = Grasp::new(20.0, 20.0, 0.0, 10.0, 10.0, 1.0);
        let style = OverlayStyle { opacity: 0.5, ..OverlayStyle::default() };
        draw_grasp(&mut img, &g, Rgb([200, 100, 0]), &style);
        assert_eq!(*img.get_pixel(25, 20), Rgb([100, 50, 0]));
    }

    #[test]
    fn off_image_and_degenerate_grasps_do_not_panic() {
        let mut img = canvas();
        let before = img.clone();
        let style = OverlayStyle::default();
        let far = Grasp::new(-1e6, 5e6, 1.0, 30.0, 20.0, 1.0);
        let nan = Grasp::new(f32::NAN, 0.0, 0.0, 10.0, 10.0, 1.0);
        let inf = Grasp::new(10.0, 10.0, 0.0, f32::INFINITY, 10.0, 1.0);
        draw_grasps(&mut img, &[far, nan, inf], &style);
        assert_eq!(img, before);
        // A huge triangle crossing the image draws only the visible part, quickly.
        let huge = Grasp::new(50.0, 40.0, 0.3, 1e5, 1e5, 1.0);
        draw_grasps(&mut img, &[huge], &style);
        // A zero-size grasp is a dot.
        let dot = Grasp::new(10.0, 10.0, 0.0, 0.0, 0.0, 1.0);
        draw_grasps(&mut img, &[dot], &style);
        assert_eq!(*img.get_pixel(10, 10), RANK_PALETTE[0]);
        let mut empty = RgbImage::new(0, 0);
        draw_grasps(&mut empty, &[dot], &style);
    }

    fn checks(n: usize, failing: &[(usize, Feasibility)]) -> Vec<Feasibility> {
        let mut all = vec![Feasibility::default(); n];
        for &(i, f) in failing {
            all[i] = f;
        }
        all
    }

    #[test]
    fn without_depth_or_failures_the_checked_drawing_is_the_plain_one() {
        let grasps = [
            Grasp::new(40.0, 40.0, 0.3, 20.0, 20.0, 0.9),
            Grasp::new(60.0, 30.0, 2.0, 30.0, 12.0, 0.6),
            Grasp::new(-5.0, 70.0, 4.0, 25.0, 15.0, 0.2),
        ];
        for style in [
            OverlayStyle::default(),
            OverlayStyle { colour_by: ColourBy::Confidence, opacity: 0.6, ..Default::default() },
        ] {
            let mut plain = canvas();
            draw_grasps(&mut plain, &grasps, &style);
            let mut unchecked = canvas();
            draw_checked(&mut unchecked, &grasps, None, &style);
            assert_eq!(unchecked, plain);
            let mut passing = canvas();
            draw_checked(&mut passing, &grasps, Some(&checks(3, &[])), &style);
            assert_eq!(passing, plain);
        }
    }

    #[test]
    fn a_failing_grasp_is_dashed_in_its_colour_with_its_letters_and_the_legend() {
        let mut img = RgbImage::from_pixel(480, 480, BG);
        // theta = 0: apex (200, 240), base edge on x = 300 from y = 190 to 290.
        let g = Grasp::new(250.0, 240.0, 0.0, 100.0, 100.0, 0.9);
        let collision =
            Feasibility { finger_collision: true, depth_unreliable: true, ..Default::default() };
        assert_eq!(check_letters(&collision), "UC");
        assert_eq!(check_letters(&Feasibility::default()), "");
        draw_checked(&mut img, &[g], Some(&checks(1, &[(0, collision)])), &OverlayStyle::default());
        // Along the base edge (away from the finger dots): dashes and gaps.
        let on: Vec<bool> =
            (200..280).map(|y| *img.get_pixel(300, y) == INFEASIBLE_COLOUR).collect();
        let drawn = on.iter().filter(|&&b| b).count();
        assert!(drawn > 30 && drawn < 70, "dashed: {drawn} of 80 drawn");
        assert!(on.windows(2).filter(|w| w[0] != w[1]).count() >= 8, "too few dashes");
        assert!(!img.pixels().any(|p| *p == RANK_PALETTE[0]), "drawn in the rank colour");
        // The letters beside the apex and the legend in the corner: red on black boxes.
        let red_in = |x0: u32, y0: u32, x1: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .any(|(x, y)| *img.get_pixel(x, y) == INFEASIBLE_COLOUR)
        };
        assert!(red_in(205, 245, 230, 265), "no letters beside the apex");
        assert!(red_in(4, 4, 100, 20), "no legend");
        assert_eq!(*img.get_pixel(4, 4), LABEL_BACKGROUND);
        // A passing grasp beside a failing one keeps its rank colour.
        let mut two = RgbImage::from_pixel(480, 480, BG);
        let ok = Grasp::new(100.0, 400.0, 0.0, 40.0, 40.0, 0.8);
        draw_checked(
            &mut two,
            &[ok, g],
            Some(&checks(2, &[(1, collision)])),
            &OverlayStyle::default(),
        );
        assert_eq!(*two.get_pixel(120, 400), RANK_PALETTE[0]);
    }

    #[test]
    fn huge_and_degenerate_failing_grasps_do_not_panic() {
        let mut img = canvas();
        let bad = Feasibility { no_valid_depth: true, ..Default::default() };
        let grasps = [
            Grasp::new(50.0, 40.0, 0.3, 1e7, 1e7, 1.0),
            Grasp::new(f32::NAN, 0.0, 0.0, 10.0, 10.0, 1.0),
            Grasp::new(10.0, 10.0, 0.0, 0.0, 0.0, 1.0),
        ];
        let started = std::time::Instant::now();
        draw_checked(
            &mut img,
            &grasps,
            Some(&checks(3, &[(0, bad), (1, bad), (2, bad)])),
            &OverlayStyle::default(),
        );
        assert!(started.elapsed().as_secs_f32() < 2.0);
        // Fewer checks than grasps: the rest are drawn as passing.
        draw_checked(&mut img, &grasps, Some(&[]), &OverlayStyle::default());
    }
}
