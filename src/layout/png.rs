//! Layout, images: a frame's image is PNG bytes in `observation.image.bytes`; this reads a PNG's size from its
//! header (IHDR) without decoding, for the writer (pass-through frames) and `check` alike.

/// The (width, height) of a PNG from its IHDR chunk (signature, length 13, `IHDR`, width, height), without
/// decoding; `None` when the bytes do not start that way.
#[must_use]
pub fn png_dimensions(bytes: &[u8]) -> Option<(u32, u32)> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
    let head = bytes.get(..24)?;
    if head[..8] != SIGNATURE || head[8..12] != [0, 0, 0, 13] || &head[12..16] != b"IHDR" {
        return None;
    }
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    Some((be(&head[16..20]), be(&head[20..24])))
}

#[cfg(test)]
mod tests {
    use image::ImageEncoder as _;

    use super::*;

    #[test]
    fn png_header_gives_dimensions() {
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&[0u8; 5 * 3 * 3], 5, 3, image::ExtendedColorType::Rgb8)
            .expect("encodes");
        assert_eq!(png_dimensions(&png), Some((5, 3)));
        assert_eq!(png_dimensions(b"not a png at all, really not"), None);
        assert_eq!(png_dimensions(&png[..20]), None);
    }
}
