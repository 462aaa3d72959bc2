//! A 3x5 pixel bitmap font of the capital letters, digits and a few signs, for the short labels
//! the overlay draws (the flags of infeasible grasps and their legend): no font file, no crate.

use image::{Rgb, RgbImage};

/// Width and height of a glyph, in font pixels; glyphs are one font pixel apart.
pub const GLYPH: (u32, u32) = (3, 5);

/// The rows of `c` (upper case; lower case is drawn as upper), 3 bits each, most significant bit
/// left; a blank for a character the font does not have.
fn rows(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        'A' => [0b010, 0b101, 0b111, 0b101, 0b101],
        'B' => [0b110, 0b101, 0b110, 0b101, 0b110],
        'C' => [0b011, 0b100, 0b100, 0b100, 0b011],
        'D' => [0b110, 0b101, 0b101, 0b101, 0b110],
        'E' => [0b111, 0b100, 0b110, 0b100, 0b111],
        'F' => [0b111, 0b100, 0b110, 0b100, 0b100],
        'G' => [0b011, 0b100, 0b101, 0b101, 0b011],
        'H' => [0b101, 0b101, 0b111, 0b101, 0b101],
        'I' => [0b111, 0b010, 0b010, 0b010, 0b111],
        'K' => [0b101, 0b101, 0b110, 0b101, 0b101],
        'L' => [0b100, 0b100, 0b100, 0b100, 0b111],
        'M' => [0b101, 0b111, 0b111, 0b101, 0b101],
        'N' => [0b110, 0b101, 0b101, 0b101, 0b101],
        'O' => [0b010, 0b101, 0b101, 0b101, 0b010],
        'P' => [0b110, 0b101, 0b110, 0b100, 0b100],
        'R' => [0b110, 0b101, 0b110, 0b101, 0b101],
        'S' => [0b011, 0b100, 0b010, 0b001, 0b110],
        'T' => [0b111, 0b010, 0b010, 0b010, 0b010],
        'U' => [0b101, 0b101, 0b101, 0b101, 0b111],
        'V' => [0b101, 0b101, 0b101, 0b101, 0b010],
        'W' => [0b101, 0b101, 0b111, 0b111, 0b101],
        'Y' => [0b101, 0b101, 0b010, 0b010, 0b010],
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b110, 0b001, 0b010, 0b100, 0b111],
        '3' => [0b110, 0b001, 0b010, 0b001, 0b110],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b110, 0b001, 0b110],
        '6' => [0b011, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b110],
        ':' => [0b000, 0b010, 0b000, 0b010, 0b000],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        _ => [0; 5],
    }
}

/// The size in image pixels of `text` drawn at `scale` image pixels per font pixel.
pub fn text_size(text: &str, scale: u32) -> (u32, u32) {
    let n = text.chars().count() as u32;
    let width = if n == 0 { 0 } else { n * (GLYPH.0 + 1) - 1 };
    (width * scale, GLYPH.1 * scale)
}

/// Draws `text` with its top-left corner at `(x, y)`, `scale` image pixels per font pixel;
/// what falls outside the image is clipped.
pub fn draw_text(img: &mut RgbImage, text: &str, x: i64, y: i64, scale: u32, colour: Rgb<u8>) {
    let s = i64::from(scale.max(1));
    for (i, c) in text.chars().enumerate() {
        let left = x + i as i64 * i64::from(GLYPH.0 + 1) * s;
        for (row, bits) in rows(c).iter().enumerate() {
            for col in 0..GLYPH.0 {
                if bits >> (GLYPH.0 - 1 - col) & 1 == 1 {
                    let (px, py) = (left + i64::from(col) * s, y + row as i64 * s);
                    fill(img, [px, py, px + s, py + s], colour);
                }
            }
        }
    }
}

/// Fills the box `[x0, y0, x1, y1)` (clipped to the image) with `colour`.
pub fn fill(img: &mut RgbImage, [x0, y0, x1, y1]: [i64; 4], colour: Rgb<u8>) {
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    for y in y0.clamp(0, h)..y1.clamp(0, h) {
        for x in x0.clamp(0, w)..x1.clamp(0, w) {
            img.put_pixel(x as u32, y as u32, colour);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letters_are_drawn_where_their_bits_say_and_clipped() {
        let mut img = RgbImage::new(20, 12);
        let white = Rgb([255, 255, 255]);
        draw_text(&mut img, "T", 1, 1, 2, white);
        // T: the top row full (x 1..7), the stem in the middle column (x 3..5) below it.
        for x in 1..7 {
            assert_eq!(*img.get_pixel(x, 1), white, "top row at {x}");
        }
        assert_eq!(*img.get_pixel(3, 9), white);
        assert_eq!(*img.get_pixel(1, 9), Rgb([0, 0, 0]));
        assert_eq!(text_size("AB", 2), (14, 10));
        assert_eq!(text_size("", 2), (0, 10));
        // Off the image, and an unknown character: nothing drawn, no panic.
        let before = img.clone();
        draw_text(&mut img, "ABC", -100, -100, 3, white);
        draw_text(&mut img, "~", 10, 1, 1, white);
        assert_eq!(img, before);
    }
}
