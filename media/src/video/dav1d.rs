//! AV1 decoded in the process by libdav1d, the decoder FFmpeg's own AV1 reading uses, opened at
//! run time (`libdav1d.so.6`: dav1d 1.x, Debian's `libdav1d6`, which Debian's `ffmpeg` depends on):
//! no pipe, no child process, no build dependency. The samples come from [`super::mp4`], the RGB
//! from [`super::yuv`]. Where the library or the file's layout is not covered, [`Av1Stream::open`]
//! says so and the caller decodes through `ffmpeg`.

use std::ffi::{c_char, c_int, c_void, CStr};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::mp4::{self, Sample, Unsupported};
use super::yuv;
use crate::{Error, Result};

/// dav1d's `DAV1D_ERR(EAGAIN)`: the decoder wants the other call first.
const EAGAIN: c_int = -11;
/// `DAV1D_PIXEL_LAYOUT_I420`.
const LAYOUT_I420: c_int = 1;

/// The C structures of dav1d 1.x's `dav1d.h` that cross the boundary (layouts checked against
/// its headers: `Dav1dSettings` 96 bytes, `Dav1dPicture` 264, `Dav1dData` 72).
#[allow(dead_code)]
#[repr(C)]
struct Settings {
    n_threads: c_int,
    max_frame_delay: c_int,
    apply_grain: c_int,
    operating_point: c_int,
    all_layers: c_int,
    frame_size_limit: u32,
    allocator: [*mut c_void; 3],
    logger_cookie: *mut c_void,
    logger_callback: *mut c_void,
    strict_std_compliance: c_int,
    output_invisible_frames: c_int,
    inloop_filters: c_int,
    reserved: [u8; 20],
}

#[allow(dead_code)]
#[repr(C)]
struct DataProps {
    timestamp: i64,
    duration: i64,
    offset: i64,
    size: usize,
    user_data: [*mut c_void; 2],
}

#[allow(dead_code)]
#[repr(C)]
struct Data {
    data: *const u8,
    sz: usize,
    reference: *mut c_void,
    m: DataProps,
}

#[allow(dead_code)]
#[repr(C)]
struct Picture {
    seq_hdr: *const SequenceHeader,
    frame_hdr: *const c_void,
    data: [*mut u8; 3],
    stride: [isize; 2],
    /// `Dav1dPictureParameters`: width, height, layout, bits per component.
    w: c_int,
    h: c_int,
    layout: c_int,
    bpc: c_int,
    m: DataProps,
    rest: [*mut c_void; 18],
}

const _: () = assert!(std::mem::size_of::<Settings>() == 96);
const _: () = assert!(std::mem::size_of::<Data>() == 72);
const _: () = assert!(std::mem::size_of::<Picture>() == 264);

/// The start of `Dav1dSequenceHeader` (1,484 bytes in 1.0); only these fields are read.
#[allow(dead_code)]
#[repr(C)]
struct SequenceHeader {
    profile: c_int,
    max_width: c_int,
    max_height: c_int,
    layout: c_int,
    primaries: c_int,
    transfer: c_int,
    matrix: c_int,
    chroma_position: c_int,
    high_bit_depth: c_int,
    color_range: c_int,
}

/// Room for a whole `Dav1dSequenceHeader`, which `dav1d_parse_sequence_header` fills.
#[repr(C, align(8))]
struct SequenceHeaderRoom([u8; 4096]);

/// libdav1d's entry points.
struct Library {
    default_settings: unsafe extern "C" fn(*mut Settings),
    open: unsafe extern "C" fn(*mut *mut c_void, *const Settings) -> c_int,
    parse_sequence_header: unsafe extern "C" fn(*mut SequenceHeaderRoom, *const u8, usize) -> c_int,
    data_create: unsafe extern "C" fn(*mut Data, usize) -> *mut u8,
    data_unref: unsafe extern "C" fn(*mut Data),
    send_data: unsafe extern "C" fn(*mut c_void, *mut Data) -> c_int,
    get_picture: unsafe extern "C" fn(*mut c_void, *mut Picture) -> c_int,
    picture_unref: unsafe extern "C" fn(*mut Picture),
    close: unsafe extern "C" fn(*mut *mut c_void),
    /// `dav1d_version()`, for reports.
    version: String,
    _library: libloading::Library,
}

impl Library {
    /// libdav1d, opened on first use; `None` when the machine lacks it.
    fn get() -> Option<&'static Library> {
        static LIBRARY: OnceLock<Option<Library>> = OnceLock::new();
        LIBRARY.get_or_init(Library::open).as_ref()
    }

    #[allow(unsafe_code)]
    fn open() -> Option<Library> {
        // SAFETY: loading libdav1d runs no initialiser beyond the C runtime's; each symbol has the
        // signature of dav1d.h (API 6, the soname opened), and the structures above its layout.
        unsafe {
            let library = libloading::Library::new("libdav1d.so.6").ok()?;
            let version = *library
                .get::<unsafe extern "C" fn() -> *const c_char>(b"dav1d_version\0")
                .ok()?;
            let version = CStr::from_ptr(version()).to_string_lossy().into_owned();
            Some(Library {
                default_settings: *library.get(b"dav1d_default_settings\0").ok()?,
                open: *library.get(b"dav1d_open\0").ok()?,
                parse_sequence_header: *library.get(b"dav1d_parse_sequence_header\0").ok()?,
                data_create: *library.get(b"dav1d_data_create\0").ok()?,
                data_unref: *library.get(b"dav1d_data_unref\0").ok()?,
                send_data: *library.get(b"dav1d_send_data\0").ok()?,
                get_picture: *library.get(b"dav1d_get_picture\0").ok()?,
                picture_unref: *library.get(b"dav1d_picture_unref\0").ok()?,
                close: *library.get(b"dav1d_close\0").ok()?,
                version,
                _library: library,
            })
        }
    }

    /// Whether the sequence header in `obus` (AV1 OBUs) describes what [`yuv`] converts as FFmpeg
    /// does: 8-bit 4:2:0, BT.601 (or unstated) matrix, limited range.
    #[allow(unsafe_code)]
    fn covers(&self, obus: &[u8]) -> std::result::Result<(), Unsupported> {
        let mut room = Box::new(SequenceHeaderRoom([0; 4096]));
        // SAFETY: `room` is larger than a Dav1dSequenceHeader and aligned for it; `obus` is read
        // only within its length.
        let found = unsafe { (self.parse_sequence_header)(&mut *room, obus.as_ptr(), obus.len()) };
        if found != 0 {
            return Err(Unsupported(
                "no AV1 sequence header before the first frame".into(),
            ));
        }
        // SAFETY: the header starts with the fields of SequenceHeader, all plain integers.
        let header = unsafe { &*(room.0.as_ptr() as *const SequenceHeader) };
        colour_covered(header)
    }
}

/// Whether frames of this sequence convert by [`yuv::to_rgb`].
fn colour_covered(header: &SequenceHeader) -> std::result::Result<(), Unsupported> {
    if header.layout != LAYOUT_I420 || header.high_bit_depth != 0 {
        return Err(Unsupported("not 8-bit 4:2:0".into()));
    }
    // Matrix coefficients: unspecified, BT.470BG, BT.601 (SMPTE 170M): FFmpeg's default BT.601.
    if !matches!(header.matrix, 2 | 5 | 6) || header.color_range != 0 {
        return Err(Unsupported(format!(
            "colour matrix {} at {} range",
            header.matrix,
            if header.color_range != 0 {
                "full"
            } else {
                "limited"
            }
        )));
    }
    Ok(())
}

/// Whether in-process decoding may be tried: `DPDATA_VIDEO_DECODER` is unset or not `ffmpeg`.
fn enabled() -> bool {
    std::env::var("DPDATA_VIDEO_DECODER").map_or(true, |v| v != "ffmpeg")
}

/// What decoding a file in the process takes: the library, the open file, its track, and the
/// sample decoding starts at.
pub(super) struct Plan {
    library: &'static Library,
    reader: File,
    track: mp4::Track,
    first: usize,
}

impl Plan {
    /// The plan for `file` from `start_s` at `size` (`None`: the track's own), or why the process
    /// cannot decode it.
    pub(super) fn new(
        file: &Path,
        start_s: f64,
        size: Option<(u32, u32)>,
    ) -> Result<std::result::Result<Plan, Unsupported>> {
        let Some(library) = enabled().then(Library::get).flatten() else {
            return Ok(Err(Unsupported(if enabled() {
                "no libdav1d.so.6 on this machine".into()
            } else {
                "DPDATA_VIDEO_DECODER=ffmpeg".into()
            })));
        };
        let mut reader = File::open(file).map_err(|e| Error::io(file, e))?;
        let track = match mp4::read_track(&mut reader) {
            Ok(track) => track,
            Err(why) => return Ok(Err(why)),
        };
        if track.codec != *b"av01" {
            return Ok(Err(Unsupported(format!(
                "codec {}",
                String::from_utf8_lossy(&track.codec)
            ))));
        }
        let size = size.unwrap_or(track.size);
        if track.size != size || size.0 % 2 == 1 || size.1 % 2 == 1 {
            let (w, h) = track.size;
            return Ok(Err(Unsupported(format!("{w}x{h} frames"))));
        }
        let timescale = f64::from(track.timescale);
        let first = track
            .samples
            .iter()
            .rposition(|s| s.sync && s.pts as f64 / timescale <= start_s)
            .unwrap_or(0);
        let Some(sample) = track.samples.get(first) else {
            return Ok(Err(Unsupported("no samples".into())));
        };
        // The sequence header: in av1C's configOBUs (after its 4 bytes), else in the key frame.
        let mut obus = track.config.get(4..).unwrap_or_default().to_vec();
        if obus.is_empty() {
            obus = read_sample(&reader, file, sample)?;
        }
        if let Err(why) = library.covers(&obus) {
            return Ok(Err(why));
        }
        Ok(Ok(Plan {
            library,
            reader,
            track,
            first,
        }))
    }

    /// `libdav1d` and its version.
    pub(super) fn decoder_name(&self) -> String {
        format!("libdav1d {}", self.library.version)
    }
}

/// The frames of one AV1 track from a key frame on, decoded by libdav1d.
pub(super) struct Av1Stream {
    library: &'static Library,
    context: *mut c_void,
    file: PathBuf,
    reader: File,
    samples: Vec<Sample>,
    timescale: f64,
    /// The next sample to send.
    next: usize,
    /// A sample the decoder did not take yet.
    pending: Option<Data>,
    size: (u32, u32),
}

// SAFETY: a dav1d context may be used from any thread, one call at a time; the stream owns it and
// every call takes `&mut self`.
#[allow(unsafe_code)]
unsafe impl Send for Av1Stream {}

impl Av1Stream {
    /// Starts at the key frame at or before `start_s` in `file`, `size` the frames' expected
    /// width and height (`None`: the track's own). `Ok(Err(why))` when in-process decoding does not cover the file (no
    /// libdav1d, another codec, another layout or colour description): decode it with `ffmpeg`.
    pub(super) fn open(
        file: &Path,
        start_s: f64,
        size: Option<(u32, u32)>,
    ) -> Result<std::result::Result<Av1Stream, Unsupported>> {
        let plan = match Plan::new(file, start_s, size)? {
            Ok(plan) => plan,
            Err(why) => return Ok(Err(why)),
        };
        let size = plan.track.size;
        let context = open_decoder(plan.library, file, size)?;
        Ok(Ok(Av1Stream {
            library: plan.library,
            context,
            file: file.to_path_buf(),
            reader: plan.reader,
            samples: plan.track.samples,
            timescale: f64::from(plan.track.timescale),
            next: plan.first,
            pending: None,
            size,
        }))
    }

    /// The next frame: its time (seconds) and RGB pixels; `None` after the last.
    pub(super) fn next_frame(&mut self) -> Result<Option<(f64, Vec<u8>)>> {
        // Each round either gets a picture, or gives the decoder a sample, or ends: the decoder
        // never asks for both calls at once twice running.
        let mut stalls = 0;
        loop {
            if let Some(frame) = self.picture()? {
                return Ok(Some(frame));
            }
            if self.pending.is_none() {
                let Some(sample) = self.samples.get(self.next).copied() else {
                    // Drained: a last call returns what the decoder still holds.
                    return self.picture();
                };
                self.pending = Some(self.data(&sample)?);
                self.next += 1;
            }
            if self.send()? {
                stalls = 0;
            } else {
                stalls += 1;
                if stalls > 1 {
                    return Err(self.failure("libdav1d takes no data and gives no picture", 0));
                }
            }
        }
    }

    /// A picture the decoder has ready, converted.
    #[allow(unsafe_code)]
    fn picture(&mut self) -> Result<Option<(f64, Vec<u8>)>> {
        // SAFETY: Picture is plain data the call fills (zeroed is its empty state).
        let mut picture: Picture = unsafe { std::mem::zeroed() };
        // SAFETY: the context is open; `picture` is a Dav1dPicture.
        let status = unsafe { (self.library.get_picture)(self.context, &mut picture) };
        if status == EAGAIN {
            return Ok(None);
        }
        if status != 0 {
            return Err(self.failure("libdav1d failed to decode a frame", status));
        }
        let frame = self.convert(&picture);
        // SAFETY: the picture came from dav1d_get_picture and is released once.
        unsafe { (self.library.picture_unref)(&mut picture) };
        frame.map(Some)
    }

    /// The picture as RGB, with its time.
    #[allow(unsafe_code)]
    fn convert(&self, picture: &Picture) -> Result<(f64, Vec<u8>)> {
        let (width, height) = self.size;
        if (picture.w, picture.h) != (width as c_int, height as c_int) {
            return Err(Error::format(
                &self.file,
                format!(
                    "its frames are {}x{}, the feature's shape says {width}x{height}",
                    picture.w, picture.h
                ),
            ));
        }
        let layout = if picture.seq_hdr.is_null() {
            Err(Unsupported("no sequence header".into()))
        } else if picture.layout != LAYOUT_I420 || picture.bpc != 8 {
            Err(Unsupported("not 8-bit 4:2:0".into()))
        } else {
            // SAFETY: a decoded picture holds its sequence header while it is referenced.
            colour_covered(unsafe { &*picture.seq_hdr })
        };
        if let Err(Unsupported(why)) = layout {
            return Err(Error::format(
                &self.file,
                format!(
                    "its frames change to {why} within the stream; \
                     decode it with DPDATA_VIDEO_DECODER=ffmpeg"
                ),
            ));
        }
        let (w, h) = (width as usize, height as usize);
        let (luma_stride, chroma_stride) = (picture.stride[0], picture.stride[1]);
        if luma_stride < w as isize || chroma_stride < w.div_ceil(2) as isize {
            return Err(Error::format(
                &self.file,
                "libdav1d gave a frame of negative or short rows",
            ));
        }
        let (luma_stride, chroma_stride) = (luma_stride as usize, chroma_stride as usize);
        let chroma_rows = h.div_ceil(2);
        // SAFETY: dav1d's planes hold `h` rows of `stride[0]` bytes (luma) and `h / 2` rows of
        // `stride[1]` (each chroma plane) while the picture is referenced; the last row is read
        // only up to the frame's width.
        let (y, u, v) = unsafe {
            (
                std::slice::from_raw_parts(picture.data[0], luma_stride * (h - 1) + w),
                std::slice::from_raw_parts(
                    picture.data[1],
                    chroma_stride * (chroma_rows - 1) + w.div_ceil(2),
                ),
                std::slice::from_raw_parts(
                    picture.data[2],
                    chroma_stride * (chroma_rows - 1) + w.div_ceil(2),
                ),
            )
        };
        let mut rgb = vec![0u8; w * h * 3];
        yuv::to_rgb(
            yuv::Planes {
                y,
                u,
                v,
                luma_stride,
                chroma_stride,
            },
            (w, h),
            &mut rgb,
        );
        Ok((picture.m.timestamp as f64 / self.timescale, rgb))
    }

    /// `sample`'s bytes in a dav1d data buffer, stamped with its time.
    #[allow(unsafe_code)]
    fn data(&self, sample: &Sample) -> Result<Data> {
        // SAFETY: Data is plain data; zeroed is its empty state.
        let mut data: Data = unsafe { std::mem::zeroed() };
        // SAFETY: dav1d allocates `size` bytes (checked by mp4 to lie within the file) and gives
        // them to `data`; the buffer is filled before it is sent, and released on error.
        let buffer = unsafe { (self.library.data_create)(&mut data, sample.size as usize) };
        if buffer.is_null() {
            return Err(self.failure("libdav1d could not allocate a sample", 0));
        }
        // SAFETY: `buffer` holds `sample.size` bytes.
        let bytes = unsafe { std::slice::from_raw_parts_mut(buffer, sample.size as usize) };
        if let Err(e) = self.reader.read_exact_at(bytes, sample.offset) {
            // SAFETY: `data` holds the buffer just created.
            unsafe { (self.library.data_unref)(&mut data) };
            return Err(Error::io(&self.file, e));
        }
        data.m.timestamp = sample.pts;
        Ok(data)
    }

    /// Sends the pending sample; `false` when the decoder wants a picture taken first.
    #[allow(unsafe_code)]
    fn send(&mut self) -> Result<bool> {
        let Some(data) = self.pending.as_mut() else {
            return Ok(true);
        };
        // SAFETY: the context is open and `data` a buffer from dav1d_data_create; on success the
        // decoder takes what it consumed and leaves `data` empty.
        let status = unsafe { (self.library.send_data)(self.context, data) };
        match status {
            0 if data.sz == 0 => {
                self.pending = None;
                Ok(true)
            }
            0 => Ok(true),
            EAGAIN => Ok(false),
            _ => Err(self.failure("libdav1d refused a sample", status)),
        }
    }

    /// An error naming the file and the sample last sent.
    fn failure(&self, what: &str, status: c_int) -> Error {
        Error::format(
            &self.file,
            format!(
                "{what} (sample {} of {}, status {status}, libdav1d {})",
                self.next,
                self.samples.len(),
                self.library.version
            ),
        )
    }
}

impl Drop for Av1Stream {
    #[allow(unsafe_code)]
    fn drop(&mut self) {
        // SAFETY: the pending buffer and the context are released once, here.
        unsafe {
            if let Some(data) = self.pending.as_mut() {
                (self.library.data_unref)(data);
            }
            (self.library.close)(&mut self.context);
        }
    }
}

/// Frames smaller than this (320x240) decode on one thread: dav1d's frame threads cost more than
/// they give on them (Push-T's 96x96 frames: 1.1-1.6 s on one thread, 2.3-2.6 s on two, 25,650
/// frames), while 640x480 frames decode faster on every core.
const ONE_THREAD_BELOW_PIXELS: u64 = 320 * 240;

/// A dav1d decoder, silent (errors come back as statuses), refusing frames larger than `size`:
/// on every core, or on one for small frames.
#[allow(unsafe_code)]
fn open_decoder(library: &Library, file: &Path, size: (u32, u32)) -> Result<*mut c_void> {
    // SAFETY: dav1d_default_settings fills the whole Settings; the logger is turned off by a null
    // callback, which dav1d checks.
    let mut settings: Settings = unsafe { std::mem::zeroed() };
    unsafe { (library.default_settings)(&mut settings) };
    settings.logger_callback = std::ptr::null_mut();
    settings.frame_size_limit = size.0.saturating_mul(size.1);
    if u64::from(size.0) * u64::from(size.1) < ONE_THREAD_BELOW_PIXELS {
        settings.n_threads = 1;
    }
    let mut context = std::ptr::null_mut();
    // SAFETY: `context` receives the decoder, or stays null on failure.
    let status = unsafe { (library.open)(&mut context, &settings) };
    if status != 0 || context.is_null() {
        return Err(Error::format(
            file,
            format!(
                "libdav1d {} would not start (status {status})",
                library.version
            ),
        ));
    }
    Ok(context)
}

/// The bytes of `sample` in `file`.
fn read_sample(reader: &File, file: &Path, sample: &Sample) -> Result<Vec<u8>> {
    let mut bytes = vec![0u8; sample.size as usize];
    reader
        .read_exact_at(&mut bytes, sample.offset)
        .map_err(|e| Error::io(file, e))?;
    Ok(bytes)
}
