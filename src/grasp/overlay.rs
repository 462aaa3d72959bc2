//! Drawing grasps on an image for people debugging a cell: anti-aliased triangle edges, a dot on
//! the apex (the single finger) and smaller dots on the two base fingers, coloured by rank or by
//! confidence. Best grasps are drawn last, on top.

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
}
