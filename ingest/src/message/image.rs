//! Camera messages: `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8) and
//! `sensor_msgs/CompressedImage` (jpeg, png), kept as payloads until a frame is chosen, then decoded to
//! RGB at the configured size.

use dpdata_media::images::{decode, resize_rgb};
use image::RgbImage;

use super::definition::Registry;
use super::value::{decode_message, Keep, Value};
use super::wire::{Cursor, WireFormat};
use super::{Codec, MessageError};

/// The bytes of one camera message, not yet decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ImagePayload {
    /// `sensor_msgs/Image`.
    Raw {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// Pixel encoding (`rgb8`, ...).
        encoding: String,
        /// Bytes per row.
        step: u32,
        /// Pixels.
        data: Vec<u8>,
    },
    /// `sensor_msgs/CompressedImage`: a JPEG or PNG file.
    Compressed(Vec<u8>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Raw {
        height: usize,
        width: usize,
        encoding: usize,
        step: usize,
        data: usize,
    },
    Compressed {
        data: usize,
    },
}

/// Takes camera payloads out of one channel's messages.
#[derive(Debug, Clone)]
pub struct ImageReader {
    registry: Registry,
    format: WireFormat,
    kind: Kind,
    keep: Keep,
}

impl ImageReader {
    /// A reader for a channel whose type is `sensor_msgs/Image` or `sensor_msgs/CompressedImage`.
    pub fn new(codec: &Codec) -> Result<ImageReader, MessageError> {
        let Codec::Ros { registry, format } = codec else {
            return Err(MessageError::Unsupported(
                "images come from sensor_msgs/Image or sensor_msgs/CompressedImage, not JSON"
                    .into(),
            ));
        };
        let def = registry.root_def();
        // Every field looked up is one the payload needs, so it goes into the keep mask.
        let mut fields = vec![None; def.fields.len()];
        let mut index = |name: &str| {
            let at = def.field_index(name).ok_or_else(|| {
                MessageError::Unsupported(format!("{} has no field `{name}`", def.name))
            })?;
            fields[at] = Some(Keep::All);
            Ok::<usize, MessageError>(at)
        };
        let kind = match def.name.as_str() {
            "sensor_msgs/Image" => Kind::Raw {
                height: index("height")?,
                width: index("width")?,
                encoding: index("encoding")?,
                step: index("step")?,
                data: index("data")?,
            },
            "sensor_msgs/CompressedImage" => Kind::Compressed {
                data: index("data")?,
            },
            other => {
                return Err(MessageError::Unsupported(format!(
                "{other} is not an image type (sensor_msgs/Image or sensor_msgs/CompressedImage)"
            )))
            }
        };
        Ok(ImageReader {
            registry: registry.clone(),
            format: *format,
            kind,
            keep: Keep::Fields(fields),
        })
    }

    /// The payload of one message.
    pub fn payload(&self, data: &[u8]) -> Result<ImagePayload, MessageError> {
        let mut cursor = Cursor::new(data, self.format)?;
        let Value::Struct(mut fields) = decode_message(&self.registry, &mut cursor, &self.keep)?
        else {
            return Err(MessageError::Image("not a message".into()));
        };
        let number = |fields: &[Value], i: usize| match fields.get(i) {
            Some(Value::UInt(v)) => Ok(*v as u32),
            _ => Err(MessageError::Image(
                "a size field is not an unsigned integer".into(),
            )),
        };
        // The pixels are moved out of the decoded message, not copied.
        let take_bytes = |fields: &mut [Value], i: usize| match fields
            .get_mut(i)
            .map(|v| std::mem::replace(v, Value::Skipped))
        {
            Some(Value::Bytes(b)) => Ok(b),
            _ => Err(MessageError::Image("`data` is not a byte array".into())),
        };
        Ok(match self.kind {
            Kind::Raw {
                height,
                width,
                encoding,
                step,
                data,
            } => ImagePayload::Raw {
                width: number(&fields, width)?,
                height: number(&fields, height)?,
                encoding: match fields.get(encoding) {
                    Some(Value::Str(s)) => s.clone(),
                    _ => String::new(),
                },
                step: number(&fields, step)?,
                data: take_bytes(&mut fields, data)?,
            },
            Kind::Compressed { data } => ImagePayload::Compressed(take_bytes(&mut fields, data)?),
        })
    }
}

impl ImagePayload {
    /// The compressed bytes (a PNG or JPEG message), which a frame format may store as they are.
    pub fn compressed(&self) -> Option<&[u8]> {
        match self {
            ImagePayload::Compressed(bytes) => Some(bytes),
            ImagePayload::Raw { .. } => None,
        }
    }

    /// The frame as RGB rows of `width` x `height` pixels (resized with [`resize_rgb`]'s triangle filter if needed).
    pub fn to_rgb(&self, height: u32, width: u32) -> Result<Vec<u8>, MessageError> {
        let bad = |reason: String| MessageError::Image(reason);
        let image = match self {
            ImagePayload::Compressed(bytes) => {
                let frame = decode(bytes, "compressed image").map_err(|e| bad(e.to_string()))?;
                let pixels = expand(frame.pixels, frame.channels as usize, false)?;
                RgbImage::from_raw(frame.width, frame.height, pixels)
            }
            ImagePayload::Raw {
                width: w,
                height: h,
                encoding,
                step,
                data,
            } => {
                let (channels, bgr) = match encoding.as_str() {
                    "rgb8" => (3, false),
                    "bgr8" => (3, true),
                    "rgba8" => (4, false),
                    "bgra8" => (4, true),
                    "mono8" | "8UC1" => (1, false),
                    other => return Err(bad(format!("image encoding `{other}` is not supported (rgb8, bgr8, rgba8, bgra8, mono8)"))),
                };
                let row = *w as usize * channels;
                let step = *step as usize;
                if step < row || data.len() < step * (*h as usize).saturating_sub(1) + row {
                    return Err(bad(format!(
                        "a {w}x{h} {encoding} image needs {} bytes with step {step}, it has {}",
                        step * *h as usize,
                        data.len()
                    )));
                }
                let mut packed = Vec::with_capacity(row * *h as usize);
                for r in 0..*h as usize {
                    packed.extend_from_slice(&data[r * step..r * step + row]);
                }
                RgbImage::from_raw(*w, *h, expand(packed, channels, bgr)?)
            }
        }
        .ok_or_else(|| bad("image size does not match its pixels".into()))?;
        if image.dimensions() == (width, height) {
            return Ok(image.into_raw());
        }
        resize_rgb(image.as_raw(), image.dimensions(), (width, height))
            .map_err(|e| bad(e.to_string()))
    }
}

/// `channels`-channel pixels as RGB (gray replicated, alpha dropped, BGR swapped); RGB pixels are
/// given back as they are, not copied.
fn expand(pixels: Vec<u8>, channels: usize, bgr: bool) -> Result<Vec<u8>, MessageError> {
    if channels == 3 && !bgr {
        return Ok(pixels);
    }
    let mut out = Vec::with_capacity(pixels.len() / channels.max(1) * 3);
    match channels {
        1 => pixels.iter().for_each(|g| out.extend([*g, *g, *g])),
        3 | 4 => pixels.chunks_exact(channels).for_each(|p| {
            if bgr {
                out.extend([p[2], p[1], p[0]]);
            } else {
                out.extend([p[0], p[1], p[2]]);
            }
        }),
        other => return Err(MessageError::Image(format!("{other} channels"))),
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdata_media::images::encode_png;

    #[test]
    fn only_rgb8_pngs_of_the_target_size_pass_as_they_are() {
        use dpdata_media::images::{Frame, FrameFormat};
        let store = |payload: &ImagePayload, (height, width)| {
            FrameFormat::Png
                .store(payload.compressed(), (width, height, 3), || {
                    let pixels = payload.to_rgb(height, width).expect("rgb");
                    Ok::<_, dpdata_media::Error>(Frame {
                        width,
                        height,
                        channels: 3,
                        pixels,
                    })
                })
                .expect("store")
        };
        let rgb = encode_png(&[7u8; 4 * 3 * 3], 4, 3, 3).expect("png");
        let payload = ImagePayload::Compressed(rgb.clone());
        assert_eq!(store(&payload, (3, 4)), rgb);
        assert_ne!(store(&payload, (4, 4)), rgb, "resized");
        let gray = ImagePayload::Compressed(encode_png(&[7u8; 12], 4, 3, 1).expect("png"));
        assert_eq!(store(&gray, (3, 4)), rgb, "gray is expanded to RGB");
        assert_eq!(gray.to_rgb(3, 4).expect("decode"), vec![7u8; 36]);
        let raw = ImagePayload::Raw {
            width: 4,
            height: 3,
            encoding: "rgb8".into(),
            step: 12,
            data: vec![7; 36],
        };
        assert_eq!(raw.compressed(), None);
        assert_eq!(store(&raw, (3, 4)), rgb);
    }

    #[test]
    fn raw_images_honour_step_and_channel_order() {
        // 2x1 bgr8 with a padded row of 8 bytes.
        let raw = ImagePayload::Raw {
            width: 2,
            height: 1,
            encoding: "bgr8".into(),
            step: 8,
            data: vec![1, 2, 3, 4, 5, 6, 0, 0],
        };
        assert_eq!(raw.to_rgb(1, 2).expect("rgb"), vec![3, 2, 1, 6, 5, 4]);
        let short = ImagePayload::Raw {
            width: 640,
            height: 480,
            encoding: "rgb8".into(),
            step: 1920,
            data: vec![0; 30],
        };
        assert!(short
            .to_rgb(4, 4)
            .expect_err("short")
            .to_string()
            .contains("needs"));
    }
}
