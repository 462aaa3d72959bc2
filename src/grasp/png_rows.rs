//! PNG decoding on two threads for the camera case (8-bit RGB, not interlaced): one thread
//! inflates the image data while the calling thread unfilters the rows already inflated.
//!
//! A 640x480 camera frame spends about 2 ms inflating and 1.3 ms unfiltering (mostly Paeth)
//! in the `png` crate, one after the other on one thread. Here the two overlap, so the decode
//! costs about the inflating alone. The unfiltering is the `png` crate's own (`unfilter`) and
//! the inflating `fdeflate`'s, the decoder `png` uses, so the pixels are the same bit for bit.
//!
//! Anything else, and anything this path does not accept (a bad checksum, a truncated or
//! malformed stream, unknown critical chunks), returns `None`: the caller then decodes with the
//! `image` crate, which gives the answer and the error message it always gave.

use std::sync::mpsc;

use image::RgbImage;

/// The PNG signature.
const SIGNATURE: [u8; 8] = [137, 80, 78, 71, 13, 10, 26, 10];
/// Bytes per pixel of 8-bit RGB.
const RGB_BYTES: usize = 3;
/// Rows the inflating thread hands over at a time.
const ROWS_PER_HANDOVER: usize = 8;

/// The chunks of a PNG this path reads: the header's size and the image data, in order.
struct Layout<'a> {
    width: u32,
    height: u32,
    data: Vec<&'a [u8]>,
}

/// `bytes` decoded as 8-bit RGB on two threads; `None` where the image is not a plain 8-bit RGB
/// PNG or anything about it is not as this path expects (the caller decodes it the usual way).
/// The caller has checked the header's size against its limits.
pub fn decode_rgb8(bytes: &[u8]) -> Option<RgbImage> {
    let layout = read_layout(bytes)?;
    let (width, height) = (layout.width as usize, layout.height as usize);
    let row_len = width.checked_mul(RGB_BYTES)?;
    let mut pixels = vec![0u8; row_len.checked_mul(height)?];
    let complete = std::thread::scope(|scope| {
        let (send, receive) = mpsc::channel::<Vec<(u8, &mut [u8])>>();
        let rows = pixels.chunks_exact_mut(row_len);
        let inflating = scope.spawn(move || inflate_rows(&layout.data, row_len, rows, send));
        // The first row's previous row counts as zeros.
        let mut previous: Option<&mut [u8]> = None;
        let mut done = 0;
        for batch in receive {
            for (filter, row) in batch {
                let filter = row_filter(filter)?;
                let above = previous.as_deref().unwrap_or(&[]);
                png::benchable_apis::unfilter(filter, RGB_BYTES as u8, above, row);
                previous = Some(row);
                done += 1;
            }
        }
        let inflated = inflating.join().ok()?;
        (inflated && done == height).then_some(())
    });
    complete?;
    RgbImage::from_raw(layout.width, layout.height, pixels)
}

/// The inflating thread: inflates the concatenated `data` chunks, and as rows complete copies
/// each (without its filter byte) into the next of `rows` and sends them on with the filter
/// byte. `true` once every row was sent and the stream ended there with a valid checksum.
fn inflate_rows<'p>(
    data: &[&[u8]],
    row_len: usize,
    mut rows: std::slice::ChunksExactMut<'p, u8>,
    send: mpsc::Sender<Vec<(u8, &'p mut [u8])>>,
) -> bool {
    let stride = row_len + 1;
    let height = rows.len();
    let Some(total) = stride.checked_mul(height) else { return false };
    let mut raw = vec![0u8; total];
    let mut inflater = fdeflate::Decompressor::new();
    let (mut produced, mut sent) = (0usize, 0usize);
    for (index, chunk) in data.iter().enumerate() {
        let end_of_input = index + 1 == data.len();
        let mut input = *chunk;
        while !inflater.is_done() {
            // Output in handover-sized steps, so that rows reach the other thread early.
            let limit = ((produced / stride + ROWS_PER_HANDOVER) * stride).min(total);
            let Ok((consumed, written)) =
                inflater.read(input, &mut raw[..limit], produced, end_of_input)
            else {
                return false;
            };
            input = &input[consumed..];
            produced += written;
            let complete = produced / stride;
            if complete > sent {
                let mut batch = Vec::with_capacity(complete - sent);
                for source in raw[sent * stride..complete * stride].chunks_exact(stride) {
                    let Some(row) = rows.next() else { return false };
                    row.copy_from_slice(&source[1..]);
                    batch.push((source[0], row));
                }
                sent = complete;
                if send.send(batch).is_err() {
                    return false;
                }
            }
            if consumed == 0 && written == 0 {
                // This chunk is used up, or the rows are full and the stream goes on.
                break;
            }
        }
    }
    inflater.is_done() && produced == total && sent == height
}

/// The row filter a filter byte names.
fn row_filter(byte: u8) -> Option<png::Filter> {
    Some(match byte {
        0 => png::Filter::NoFilter,
        1 => png::Filter::Sub,
        2 => png::Filter::Up,
        3 => png::Filter::Avg,
        4 => png::Filter::Paeth,
        _ => return None,
    })
}

/// The header and the image data chunks of `bytes`, if it is an 8-bit RGB, non-interlaced PNG
/// whose chunks are all whole, with correct checksums, and include no critical chunk but
/// IHDR, PLTE (a suggested palette), IDAT and IEND.
fn read_layout(bytes: &[u8]) -> Option<Layout<'_>> {
    let mut rest = bytes.strip_prefix(&SIGNATURE)?;
    let mut header = None;
    let mut data = Vec::new();
    loop {
        let length = u32::from_be_bytes(rest.get(..4)?.try_into().ok()?) as usize;
        let kind: [u8; 4] = rest.get(4..8)?.try_into().ok()?;
        let body = rest.get(8..8usize.checked_add(length)?)?;
        let crc = u32::from_be_bytes(rest.get(8 + length..12 + length)?.try_into().ok()?);
        if crc32fast::hash(&rest[4..8 + length]) != crc {
            return None;
        }
        rest = &rest[12 + length..];
        match &kind {
            b"IHDR" if header.is_none() && body.len() == 13 => {
                let width = u32::from_be_bytes(body[0..4].try_into().ok()?);
                let height = u32::from_be_bytes(body[4..8].try_into().ok()?);
                // 8 bits, RGB, deflate, adaptive filtering, no interlacing.
                if body[8..13] != [8, 2, 0, 0, 0] || width == 0 || height == 0 {
                    return None;
                }
                header = Some((width, height));
            }
            b"IDAT" if header.is_some() => data.push(body),
            b"IEND" => break,
            b"PLTE" => {}
            // Ancillary chunks (lower-case first letter) carry nothing the pixels need.
            _ if kind[0].is_ascii_lowercase() && header.is_some() => {}
            _ => return None,
        }
    }
    let (width, height) = header?;
    (!data.is_empty()).then_some(Layout { width, height, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PNG of `image` encoded with `filter`, its image data split into chunks of at most
    /// `chunk` bytes.
    fn encode(image: &RgbImage, filter: png::Filter, chunk: usize) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, image.width(), image.height());
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            encoder.set_filter(filter);
            let mut writer = encoder.write_header().unwrap();
            let mut stream = writer.stream_writer_with_size(chunk).unwrap();
            std::io::Write::write_all(&mut stream, image.as_raw()).unwrap();
            stream.finish().unwrap();
        }
        out
    }

    fn pattern(width: u32, height: u32, seed: u32) -> RgbImage {
        let mut state = seed;
        RgbImage::from_fn(width, height, |x, y| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let noise = (state >> 24) as u8;
            image::Rgb([
                (x * 7 + y) as u8 ^ noise,
                (y * 3) as u8,
                (noise / 3).wrapping_add(x as u8),
            ])
        })
    }

    fn reference(bytes: &[u8]) -> RgbImage {
        image::load_from_memory_with_format(bytes, image::ImageFormat::Png).unwrap().into_rgb8()
    }

    #[test]
    fn every_filter_and_chunking_decodes_as_the_png_crate_does() {
        for (w, h) in [(1, 1), (2, 3), (5, 17), (64, 9), (641, 31)] {
            for filter in [
                png::Filter::NoFilter,
                png::Filter::Sub,
                png::Filter::Up,
                png::Filter::Avg,
                png::Filter::Paeth,
                png::Filter::Adaptive,
            ] {
                for chunk in [7, 1000, 1 << 20] {
                    let image = pattern(w, h, w * 31 + h);
                    let bytes = encode(&image, filter, chunk);
                    let fast = decode_rgb8(&bytes).expect("a plain RGB PNG takes the fast path");
                    assert_eq!(fast, reference(&bytes), "{w}x{h} {filter:?} chunks of {chunk}");
                    assert_eq!(fast, image);
                }
            }
        }
    }

    #[test]
    fn cornell_frames_decode_as_the_png_crate_does() {
        let raw =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/raw");
        let mut frames: Vec<_> = std::fs::read_dir(&raw)
            .unwrap_or_else(|e| panic!("{}: {e} (the Cornell data is needed)", raw.display()))
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().ends_with("r.png"))
            .collect();
        frames.sort();
        assert!(frames.len() >= 8);
        for frame in frames.iter().step_by(frames.len() / 8).take(8) {
            let bytes = std::fs::read(frame).unwrap();
            let fast = decode_rgb8(&bytes).expect("Cornell frames are 8-bit RGB");
            assert!(fast == reference(&bytes), "{}", frame.display());
        }
    }

    #[test]
    fn other_pngs_are_left_to_the_usual_decoder() {
        let rgb = pattern(9, 4, 1);
        let rgba = image::DynamicImage::ImageRgb8(rgb.clone()).into_rgba8();
        let grey = image::DynamicImage::ImageRgb8(rgb.clone()).into_luma8();
        for dynamic in
            [image::DynamicImage::ImageRgba8(rgba), image::DynamicImage::ImageLuma8(grey)]
        {
            let mut bytes = Vec::new();
            dynamic
                .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
                .unwrap();
            assert!(decode_rgb8(&bytes).is_none());
        }
        assert!(decode_rgb8(b"not a png").is_none());
        assert!(decode_rgb8(&[]).is_none());
    }

    #[test]
    fn damaged_files_are_refused_without_panicking() {
        let image = pattern(40, 30, 5);
        let bytes = encode(&image, png::Filter::Paeth, 200);
        // Cut anywhere: never a wrong image.
        for cut in (0..bytes.len()).step_by(37) {
            assert!(decode_rgb8(&bytes[..cut]).is_none(), "cut at {cut}");
        }
        // A flipped byte: a checksum catches it, or the result is what the png crate gives.
        let mut state = 7u32;
        for _ in 0..300 {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let mut damaged = bytes.clone();
            let at = (state >> 8) as usize % damaged.len();
            damaged[at] ^= 1 << (state % 8);
            if let Some(fast) = decode_rgb8(&damaged) {
                let usual = image::load_from_memory(&damaged).map(|i| i.into_rgb8());
                assert_eq!(Some(fast), usual.ok(), "byte {at}");
            }
        }
    }
}
