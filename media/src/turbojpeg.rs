//! JPEG encoding through libjpeg-turbo's TurboJPEG API (linked statically; `build.rs` finds it).
//!
//! The accurate integer DCT, and libjpeg-turbo's SIMD code for it (SSE2, AVX2, NEON) gives the
//! same bytes as its portable C, so a frame encodes to the same JPEG on every CPU.

use std::cell::RefCell;
use std::ffi::{c_char, c_int, c_uchar, c_ulong, c_void, CStr};

use crate::{Error, Result};

#[allow(unsafe_code)]
mod ffi {
    use super::{c_char, c_int, c_uchar, c_ulong, c_void};

    pub const TJPF_RGB: c_int = 0;
    pub const TJPF_GRAY: c_int = 6;
    pub const TJSAMP_420: c_int = 2;
    pub const TJSAMP_GRAY: c_int = 3;
    pub const TJFLAG_NOREALLOC: c_int = 1024;
    pub const TJFLAG_ACCURATEDCT: c_int = 4096;

    #[link(name = "turbojpeg", kind = "static")]
    extern "C" {
        pub fn tjInitCompress() -> *mut c_void;
        pub fn tjDestroy(handle: *mut c_void) -> c_int;
        pub fn tjGetErrorStr2(handle: *mut c_void) -> *mut c_char;
        pub fn tjBufSize(width: c_int, height: c_int, subsamp: c_int) -> c_ulong;
        #[allow(clippy::too_many_arguments)]
        pub fn tjCompress2(
            handle: *mut c_void,
            source: *const c_uchar,
            width: c_int,
            pitch: c_int,
            height: c_int,
            pixel_format: c_int,
            jpeg: *mut *mut c_uchar,
            jpeg_size: *mut c_ulong,
            subsamp: c_int,
            quality: c_int,
            flags: c_int,
        ) -> c_int;
    }
}

/// One thread's TurboJPEG compressor, made on its first frame and destroyed with the thread.
struct Compressor(*mut c_void);

impl Drop for Compressor {
    #[allow(unsafe_code)]
    fn drop(&mut self) {
        // SAFETY: the handle came from tjInitCompress and is destroyed once, here.
        unsafe { ffi::tjDestroy(self.0) };
    }
}

thread_local! {
    static COMPRESSOR: RefCell<Option<Compressor>> = const { RefCell::new(None) };
}

/// Encodes `pixels` (`height` rows of `width` gray or RGB pixels, `channels` 1 or 3) as a baseline
/// JPEG of `quality` (1-100): chroma subsampled 4:2:0, as Pillow and most cameras write it.
pub(crate) fn compress(
    pixels: &[u8],
    (width, height): (u32, u32),
    channels: u32,
    quality: u8,
    context: &str,
) -> Result<Vec<u8>> {
    let (format, subsamp) = match channels {
        1 => (ffi::TJPF_GRAY, ffi::TJSAMP_GRAY),
        3 => (ffi::TJPF_RGB, ffi::TJSAMP_420),
        other => {
            return Err(Error::invalid(
                context,
                format!("{other} channels: a JPEG holds 1 or 3"),
            ))
        }
    };
    let sides = 1..=65_535;
    if !sides.contains(&width) || !sides.contains(&height) {
        return Err(Error::invalid(
            context,
            "a JPEG is 1 to 65,535 pixels a side",
        ));
    }
    // In range of a c_int: at most 65,535.
    let (w, h) = (width as c_int, height as c_int);
    let expected = width as usize * height as usize * channels as usize;
    if pixels.len() != expected {
        return Err(Error::invalid(
            context,
            format!("{} bytes of pixels, expected {expected}", pixels.len()),
        ));
    }
    COMPRESSOR.with_borrow_mut(|slot| {
        let handle = match slot {
            Some(compressor) => compressor.0,
            None => {
                #[allow(unsafe_code)]
                // SAFETY: no arguments; a null handle is checked below.
                let handle = unsafe { ffi::tjInitCompress() };
                if handle.is_null() {
                    return Err(Error::invalid(context, "TurboJPEG: no compressor"));
                }
                slot.insert(Compressor(handle)).0
            }
        };
        compress_with(handle, pixels, (w, h), (format, subsamp), quality, context)
    })
}

#[allow(unsafe_code)]
fn compress_with(
    handle: *mut c_void,
    pixels: &[u8],
    (width, height): (c_int, c_int),
    (format, subsamp): (c_int, c_int),
    quality: u8,
    context: &str,
) -> Result<Vec<u8>> {
    // SAFETY: sizes in range (checked by the caller); tjBufSize reads nothing else.
    let bound = unsafe { ffi::tjBufSize(width, height, subsamp) };
    let Ok(capacity) = usize::try_from(bound) else {
        return Err(Error::invalid(context, "TurboJPEG: no output bound"));
    };
    let mut out = Vec::<u8>::with_capacity(capacity);
    let mut buffer = out.as_mut_ptr();
    let mut size = bound;
    // SAFETY: `pixels` holds `height` rows of `width` pixels of `format` (checked by the caller);
    // the output buffer holds tjBufSize bytes, and NOREALLOC keeps TurboJPEG from replacing it.
    let status = unsafe {
        ffi::tjCompress2(
            handle,
            pixels.as_ptr(),
            width,
            0,
            height,
            format,
            &mut buffer,
            &mut size,
            subsamp,
            c_int::from(quality.clamp(1, 100)),
            ffi::TJFLAG_NOREALLOC | ffi::TJFLAG_ACCURATEDCT,
        )
    };
    if status != 0 {
        // SAFETY: the handle's error string is a NUL-terminated string TurboJPEG owns.
        let message = unsafe { CStr::from_ptr(ffi::tjGetErrorStr2(handle)) };
        return Err(Error::invalid(
            context,
            format!("TurboJPEG: {}", message.to_string_lossy()),
        ));
    }
    match usize::try_from(size) {
        Ok(written) if written <= capacity && buffer == out.as_mut_ptr() => {
            // SAFETY: TurboJPEG wrote `written` bytes into `out`'s allocation.
            unsafe { out.set_len(written) };
            Ok(out)
        }
        _ => Err(Error::invalid(context, "TurboJPEG: output past its bound")),
    }
}
