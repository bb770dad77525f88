//! 8-bit YUV 4:2:0 (BT.601, limited range) to RGB, in the fixed-point arithmetic of FFmpeg's
//! swscale for this conversion on x86-64 (its unscaled `yuv420_rgb24` path, which `ffmpeg` and
//! PyAV take for `rgb24` frames of even height): each chroma sample serves its 2x2 luma block, and
//! every value is computed with swscale's 16-bit coefficients and truncating multiplies, so frames
//! come out as FFmpeg gives them (the tests compare every pixel).

/// swscale's coefficients for BT.601 at limited range (`ff_yuv2rgb_coeffs` scaled as
/// `ff_yuv2rgb_c_init_tables` does, contrast and saturation at 1): luma gain, and the chroma
/// terms of red, green and blue, each applied to `8 * value` as `(x * coefficient) >> 16`.
const Y_GAIN: i32 = 9539;
const V_TO_R: i32 = 13075;
const U_TO_G: i32 = -3209;
const V_TO_G: i32 = -6660;
const U_TO_B: i32 = 16525;
/// The luma offset (16) and chroma centre (128), times 8.
const Y_OFFSET: i32 = 128;
const C_OFFSET: i32 = 1024;

/// The three planes of one frame.
pub(super) struct Planes<'a> {
    pub(super) y: &'a [u8],
    pub(super) u: &'a [u8],
    pub(super) v: &'a [u8],
    /// Bytes from one luma row to the next.
    pub(super) luma_stride: usize,
    /// Bytes from one chroma row to the next, in both chroma planes.
    pub(super) chroma_stride: usize,
}

/// One pixel from its luma and chroma: `(8 * value - offset) * coefficient >> 16` for each term
/// (swscale's `pmulhw`), summed and clamped.
#[inline(always)]
fn pixel(y: u8, u: u8, v: u8) -> [u8; 3] {
    let term = |value: u8, offset: i32, coefficient: i32| {
        (((i32::from(value) * 8 - offset) * coefficient) >> 16) as i16
    };
    let luma = term(y, Y_OFFSET, Y_GAIN);
    let clamp = |x: i16| x.clamp(0, 255) as u8;
    [
        clamp(luma + term(v, C_OFFSET, V_TO_R)),
        clamp(luma + (term(u, C_OFFSET, U_TO_G) + term(v, C_OFFSET, V_TO_G))),
        clamp(luma + term(u, C_OFFSET, U_TO_B)),
    ]
}

/// Converts a `width` x `height` frame into `rgb` (`width * height * 3` bytes, rows packed).
pub(super) fn to_rgb(planes: Planes<'_>, (width, height): (usize, usize), rgb: &mut [u8]) {
    for (row, out) in rgb.chunks_exact_mut(width * 3).take(height).enumerate() {
        let y = &planes.y[row * planes.luma_stride..][..width];
        let chroma = (row / 2) * planes.chroma_stride;
        let u = &planes.u[chroma..][..width.div_ceil(2)];
        let v = &planes.v[chroma..][..width.div_ceil(2)];
        let done = simd::row(y, u, v, out);
        for x in done..width {
            out[x * 3..x * 3 + 3].copy_from_slice(&pixel(y[x], u[x / 2], v[x / 2]));
        }
    }
}

/// The same arithmetic 16 pixels at a time with SSE2 (every x86-64 CPU has it), as swscale's
/// own SIMD code computes it.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod simd {
    use std::arch::x86_64::*;

    use super::{C_OFFSET, U_TO_B, U_TO_G, V_TO_G, V_TO_R, Y_GAIN, Y_OFFSET};

    /// Converts the first pixels of a row, 16 at a time, into `out`; how many it converted.
    pub(super) fn row(y: &[u8], u: &[u8], v: &[u8], out: &mut [u8]) -> usize {
        let blocks = (y.len() / 16)
            .min(u.len() / 8)
            .min(v.len() / 8)
            .min(out.len() / 48);
        for block in 0..blocks {
            let mut planes = [[0u8; 16]; 3];
            // SAFETY: SSE2 is part of x86-64; each load reads 16 (luma) or 8 (chroma) bytes
            // inside the slices (`blocks` bounds them), each store writes 16 bytes of `planes`.
            unsafe {
                let zero = _mm_setzero_si128();
                let luma = _mm_loadu_si128(y.as_ptr().add(block * 16).cast());
                let cu = _mm_loadl_epi64(u.as_ptr().add(block * 8).cast());
                let cv = _mm_loadl_epi64(v.as_ptr().add(block * 8).cast());
                let scaled = |x: __m128i, offset: i32| {
                    _mm_sub_epi16(_mm_slli_epi16(x, 3), _mm_set1_epi16(offset as i16))
                };
                let gain = |x: __m128i, c: i32| _mm_mulhi_epi16(x, _mm_set1_epi16(c as i16));
                let (u16, v16) = (
                    scaled(_mm_unpacklo_epi8(cu, zero), C_OFFSET),
                    scaled(_mm_unpacklo_epi8(cv, zero), C_OFFSET),
                );
                let red = gain(v16, V_TO_R);
                let green = _mm_adds_epi16(gain(u16, U_TO_G), gain(v16, V_TO_G));
                let blue = gain(u16, U_TO_B);
                let y_lo = gain(scaled(_mm_unpacklo_epi8(luma, zero), Y_OFFSET), Y_GAIN);
                let y_hi = gain(scaled(_mm_unpackhi_epi8(luma, zero), Y_OFFSET), Y_GAIN);
                for (plane, term) in planes.iter_mut().zip([red, green, blue]) {
                    // Each chroma term serves two neighbouring pixels.
                    let lo = _mm_adds_epi16(y_lo, _mm_unpacklo_epi16(term, term));
                    let hi = _mm_adds_epi16(y_hi, _mm_unpackhi_epi16(term, term));
                    _mm_storeu_si128(plane.as_mut_ptr().cast(), _mm_packus_epi16(lo, hi));
                }
            }
            let out = &mut out[block * 48..block * 48 + 48];
            if *SSSE3 {
                // SAFETY: the CPU has SSSE3 (checked once); `out` holds 48 bytes.
                unsafe { interleave_ssse3(&planes, out) };
            } else {
                for (i, pixel) in out.chunks_exact_mut(3).enumerate() {
                    pixel.copy_from_slice(&[planes[0][i], planes[1][i], planes[2][i]]);
                }
            }
        }
        blocks * 16
    }

    /// Whether the CPU has SSSE3's byte shuffle.
    static SSSE3: std::sync::LazyLock<bool> =
        std::sync::LazyLock::new(|| is_x86_feature_detected!("ssse3"));

    /// `pshufb` masks that place plane `plane`'s bytes in the 16 output bytes from `16 * part`
    /// of 16 interleaved RGB pixels (0x80 leaves a byte zero).
    const fn mask(plane: usize, part: usize) -> [u8; 16] {
        let mut mask = [0x80u8; 16];
        let mut k = 0;
        while k < 16 {
            let byte = part * 16 + k;
            if byte % 3 == plane {
                mask[k] = (byte / 3) as u8;
            }
            k += 1;
        }
        mask
    }

    const MASKS: [[[u8; 16]; 3]; 3] = {
        let mut masks = [[[0u8; 16]; 3]; 3];
        let mut part = 0;
        while part < 3 {
            let mut plane = 0;
            while plane < 3 {
                masks[part][plane] = mask(plane, part);
                plane += 1;
            }
            part += 1;
        }
        masks
    };

    /// Interleaves 16 pixels' red, green and blue planes into `out` (48 bytes).
    #[target_feature(enable = "ssse3")]
    unsafe fn interleave_ssse3(planes: &[[u8; 16]; 3], out: &mut [u8]) {
        let load = |bytes: &[u8; 16]| _mm_loadu_si128(bytes.as_ptr().cast());
        let [r, g, b] = [load(&planes[0]), load(&planes[1]), load(&planes[2])];
        for (part, masks) in MASKS.iter().enumerate() {
            let bytes = _mm_or_si128(
                _mm_or_si128(
                    _mm_shuffle_epi8(r, load(&masks[0])),
                    _mm_shuffle_epi8(g, load(&masks[1])),
                ),
                _mm_shuffle_epi8(b, load(&masks[2])),
            );
            _mm_storeu_si128(out.as_mut_ptr().add(part * 16).cast(), bytes);
        }
    }
}

/// Elsewhere every pixel takes the scalar path.
#[cfg(not(target_arch = "x86_64"))]
mod simd {
    pub(super) fn row(_: &[u8], _: &[u8], _: &[u8], _: &mut [u8]) -> usize {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The coefficients follow from swscale's BT.601 table and its rounding
    /// (`(x * 8192 + 32768) >> 16`, floor).
    #[test]
    fn coefficients_follow_from_swscale_tables() {
        let round = |x: i64| ((x * 8192 + 32768) >> 16) as i32;
        let luma = (1i64 << 16) * 255 / 219;
        assert_eq!(round(luma), Y_GAIN);
        assert_eq!(round(104597), V_TO_R);
        assert_eq!(round(-25675), U_TO_G);
        assert_eq!(round(-53279), V_TO_G);
        assert_eq!(round(132201), U_TO_B);
        assert_eq!(((16i64 << 16) * 8 + 32768) >> 16, i64::from(Y_OFFSET));
    }

    /// The 16-pixel path gives what the pixel-by-pixel one gives, on rows of every value and a
    /// width that leaves a remainder.
    #[test]
    fn blocks_convert_as_single_pixels() {
        let (width, height) = (53, 4);
        let value = |i: usize| (i * 97 + i / 7) as u8;
        let y: Vec<u8> = (0..64 * height).map(value).collect();
        let u: Vec<u8> = (0..32 * 2).map(|i| value(i * 3 + 11)).collect();
        let v: Vec<u8> = (0..32 * 2).map(|i| value(i * 5 + 29)).collect();
        let mut rgb = vec![0u8; width * height * 3];
        let planes = Planes {
            y: &y,
            u: &u,
            v: &v,
            luma_stride: 64,
            chroma_stride: 32,
        };
        to_rgb(planes, (width, height), &mut rgb);
        for row in 0..height {
            for x in 0..width {
                let want = pixel(
                    y[row * 64 + x],
                    u[row / 2 * 32 + x / 2],
                    v[row / 2 * 32 + x / 2],
                );
                assert_eq!(
                    rgb[(row * width + x) * 3..][..3],
                    want,
                    "pixel {x} of row {row}"
                );
            }
        }
    }

    /// Limited-range black, white and grey convert exactly, and every value lies within 3 of
    /// BT.601's real-valued conversion (swscale floors each of its up to three terms).
    #[test]
    fn bt601_colours_convert() {
        let convert = |y: u8, u: u8, v: u8| {
            let mut rgb = [0u8; 12];
            let planes = Planes {
                y: &[y; 4],
                u: &[u],
                v: &[v],
                luma_stride: 2,
                chroma_stride: 1,
            };
            to_rgb(planes, (2, 2), &mut rgb);
            assert!(rgb.chunks(3).all(|p| p == &rgb[..3]));
            [rgb[0], rgb[1], rgb[2]]
        };
        assert_eq!(convert(16, 128, 128), [0, 0, 0]);
        assert_eq!(convert(235, 128, 128), [255, 255, 255]);
        assert_eq!(convert(126, 128, 128), [128, 128, 128]);
        for y in (16..=235u8).step_by(7) {
            for u in (16..=240u8).step_by(8) {
                for v in (16..=240u8).step_by(8) {
                    let l = (f64::from(y) - 16.0) * 255.0 / 219.0;
                    let cb = (f64::from(u) - 128.0) * 255.0 / 224.0;
                    let cr = (f64::from(v) - 128.0) * 255.0 / 224.0;
                    let exact = [
                        l + 1.402 * cr,
                        l - 0.344136 * cb - 0.714136 * cr,
                        l + 1.772 * cb,
                    ];
                    for (got, want) in convert(y, u, v).into_iter().zip(exact) {
                        let want = want.clamp(0.0, 255.0);
                        assert!(
                            (f64::from(got) - want).abs() < 3.0,
                            "{y} {u} {v}: {got} against {want}"
                        );
                    }
                }
            }
        }
    }
}
