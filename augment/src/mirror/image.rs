//! Camera images mirrored with the world: flips and (anti-)transposes of HWC pixels.

use crate::config::ImageMap;

/// Whether a map needs a square image.
pub fn needs_square(map: ImageMap) -> bool {
    matches!(map, ImageMap::Transpose | ImageMap::AntiTranspose)
}

/// The mirrored HWC pixels of a `height x width x channels` frame (square for the transposes).
pub fn mirror(
    pixels: &[u8],
    height: usize,
    width: usize,
    channels: usize,
    map: ImageMap,
) -> Vec<u8> {
    let mut out = vec![0u8; pixels.len()];
    for i in 0..height {
        for j in 0..width {
            let (si, sj) = match map {
                ImageMap::FlipH => (i, width - 1 - j),
                ImageMap::FlipV => (height - 1 - i, j),
                ImageMap::Transpose => (j, i),
                ImageMap::AntiTranspose => (height - 1 - j, width - 1 - i),
            };
            let (to, from) = ((i * width + j) * channels, (si * width + sj) * channels);
            out[to..to + channels].copy_from_slice(&pixels[from..from + channels]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_move_pixels_as_documented_and_undo_themselves() {
        // 3x3 gray: value = 10 * row + col.
        let pixels: Vec<u8> = (0..9).map(|k| (10 * (k / 3) + k % 3) as u8).collect();
        let at = |p: &[u8], i: usize, j: usize| p[i * 3 + j];
        let h = mirror(&pixels, 3, 3, 1, ImageMap::FlipH);
        assert_eq!(at(&h, 0, 0), 2);
        let v = mirror(&pixels, 3, 3, 1, ImageMap::FlipV);
        assert_eq!(at(&v, 0, 1), 21);
        let t = mirror(&pixels, 3, 3, 1, ImageMap::Transpose);
        assert_eq!(at(&t, 0, 2), 20);
        let a = mirror(&pixels, 3, 3, 1, ImageMap::AntiTranspose);
        // out[i, j] = in[2 - j, 2 - i]
        assert_eq!(at(&a, 0, 1), at(&pixels, 1, 2));
        for map in [
            ImageMap::FlipH,
            ImageMap::FlipV,
            ImageMap::Transpose,
            ImageMap::AntiTranspose,
        ] {
            let once = mirror(&pixels, 3, 3, 1, map);
            assert_eq!(mirror(&once, 3, 3, 1, map), pixels, "{map:?}");
        }
    }
}
