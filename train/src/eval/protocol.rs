//! The JSON-lines protocol of `dpdata serve`: one request per line in, one reply per line out.
//!
//! Request: `{"obs": [[...], [...]]}` with the last To raw observation rows, oldest first, each
//! `obs_dim` values in the run's feature order, or `{"observation": [{"observation.state": [...]},
//! ...]}` keyed by feature name; optional `"seed"`, `"id"` and `"task"` (the instruction of a run
//! trained with one). An image-conditioned run takes the `observation` form, each step also
//! holding every camera by its feature name: `{"png": "<base64 PNG>"}` or `{"shape": [H, W, C],
//! "bytes": "<base64 HWC uint8>"}`, the size the camera's frames had in the training data.
//! Reply: `{"id": ..., "actions": [[...] x Ta]}`, or `{"id": ..., "error": "..."}`.
//!
//! Untrusted input: a line holds at most [`MAX_REQUEST_BYTES`] ([`next_line`] skips a longer one
//! without holding it), so every array a request makes the server allocate is bounded by the line,
//! and a camera frame is refused from its header when it is larger than the camera's.

use std::io::BufRead;

use base64::Engine;
use dpdata_media::images;
use dpdata_schemas::chunk::ObsPart;
use serde_json::{json, Value};

use crate::eval::policy::{stack_frames, Policy};
use crate::nn::vision::CameraInput;

/// The longest request line (16 MiB).
pub const MAX_REQUEST_BYTES: usize = 16 << 20;

/// What a policy observes, which a request must carry.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// To: the rows a request's observation is cut to (the most recent).
    pub obs_horizon: usize,
    /// The state features, in the run's order.
    pub features: &'a [ObsPart],
    /// The cameras.
    pub cameras: &'a [CameraInput],
}

impl Inputs<'_> {
    /// What a request to `policy` must carry.
    pub fn of(policy: &Policy) -> Inputs<'_> {
        Inputs {
            obs_horizon: policy.run.spec.obs_horizon,
            features: &policy.run.spec.obs_features,
            cameras: policy.cameras(),
        }
    }
}

/// A request that parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The request's `id`, echoed in the reply (null when it has none).
    pub id: Value,
    /// Its instruction (`None`: the server's default).
    pub task: Option<String>,
    /// Its noise seed (`None`: the server's next).
    pub seed: Option<u64>,
    /// The raw observation rows, oldest first, as sent (their widths are the policy's to check).
    pub rows: Vec<Vec<f64>>,
    /// Each camera's last To frames, oldest first (fewer padded by repeating the oldest), as HWC
    /// bytes of the camera's size; empty for a run without cameras.
    pub frames: Vec<Vec<u8>>,
}

/// A request that did not parse: the reply says why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct RequestError {
    /// The request's `id` (null when it has none or is not JSON).
    pub id: Value,
    /// What is wrong, naming the field.
    pub message: String,
}

impl Request {
    /// Parses one request line against what the policy observes.
    pub fn parse(line: &str, inputs: &Inputs) -> Result<Request, RequestError> {
        let request: Value = serde_json::from_str(line).map_err(|e| RequestError {
            id: Value::Null,
            message: format!("not JSON: {e}"),
        })?;
        let id = request.get("id").cloned().unwrap_or(Value::Null);
        let fields = || -> Result<Request, String> {
            let task = match request.get("task") {
                None | Some(Value::Null) => None,
                Some(Value::String(task)) => Some(task.clone()),
                Some(_) => return Err("`task` is not a string".into()),
            };
            Ok(Request {
                id: id.clone(),
                task,
                seed: request.get("seed").and_then(Value::as_u64),
                rows: observation_rows(inputs, &request)?,
                frames: camera_frames(inputs, &request)?,
            })
        };
        fields().map_err(|message| RequestError {
            id: id.clone(),
            message,
        })
    }
}

/// The reply to a request: its executed actions.
pub fn actions_reply(id: &Value, actions: &[Vec<f64>]) -> Value {
    json!({ "id": id, "actions": actions })
}

/// The reply to a request that failed.
pub fn error_reply(id: &Value, error: &str) -> Value {
    json!({ "id": id, "error": error })
}

/// The reply to a line over [`MAX_REQUEST_BYTES`].
pub fn oversized_reply() -> Value {
    error_reply(
        &Value::Null,
        &format!("request line over {MAX_REQUEST_BYTES} bytes (send camera frames as base64 PNG)"),
    )
}

/// Reads the next line of `input` into `line`: `None` at the end, `Some(false)` for a line over
/// [`MAX_REQUEST_BYTES`] (whose rest is skipped, never held), `Some(true)` otherwise.
pub fn next_line(input: &mut impl BufRead, line: &mut Vec<u8>) -> std::io::Result<Option<bool>> {
    line.clear();
    let read =
        std::io::Read::take(&mut *input, MAX_REQUEST_BYTES as u64 + 1).read_until(b'\n', line)?;
    if read == 0 {
        return Ok(None);
    }
    if line.last() == Some(&b'\n') || line.len() <= MAX_REQUEST_BYTES {
        return Ok(Some(true));
    }
    input.skip_until(b'\n')?;
    line.clear();
    Ok(Some(false))
}

fn numbers(value: &Value, what: &str) -> Result<Vec<f64>, String> {
    value
        .as_array()
        .ok_or_else(|| format!("{what} must be an array of numbers"))?
        .iter()
        .map(|v| {
            v.as_f64()
                .ok_or_else(|| format!("{what} holds a non-number: {v}"))
        })
        .collect()
}

fn observation_rows(inputs: &Inputs, request: &Value) -> Result<Vec<Vec<f64>>, String> {
    if let Some(rows) = request.get("obs") {
        let rows = rows.as_array().ok_or("`obs` must be an array of rows")?;
        return rows
            .iter()
            .enumerate()
            .map(|(i, r)| numbers(r, &format!("obs[{i}]")))
            .collect();
    }
    let Some(steps) = request.get("observation").and_then(Value::as_array) else {
        return Err("a request needs `obs` (rows) or `observation` (objects by feature)".into());
    };
    steps
        .iter()
        .enumerate()
        .map(|(i, step)| {
            let mut row = Vec::new();
            for part in inputs.features {
                let value = step
                    .get(&part.name)
                    .ok_or_else(|| format!("observation[{i}] has no `{}`", part.name))?;
                row.extend(numbers(value, &format!("observation[{i}].{}", part.name))?);
            }
            Ok(row)
        })
        .collect()
}

/// Each camera's last To frames from a request's `observation` steps.
fn camera_frames(inputs: &Inputs, request: &Value) -> Result<Vec<Vec<u8>>, String> {
    if inputs.cameras.is_empty() {
        return Ok(Vec::new());
    }
    let steps = request
        .get("observation")
        .and_then(Value::as_array)
        .filter(|steps| !steps.is_empty())
        .ok_or("this run looks through cameras: send `observation` objects with its frames")?;
    let to = inputs.obs_horizon;
    let recent = &steps[steps.len().saturating_sub(to)..];
    inputs
        .cameras
        .iter()
        .map(|camera| {
            let mut frames = Vec::with_capacity(recent.len());
            for (i, step) in recent.iter().enumerate() {
                let value = step
                    .get(&camera.name)
                    .ok_or_else(|| format!("observation[{i}] has no `{}`", camera.name))?;
                frames.push(frame(
                    camera,
                    value,
                    &format!("observation[{i}].{}", camera.name),
                )?);
            }
            let mut stacked = Vec::with_capacity(to * camera.frame.iter().product::<usize>());
            stack_frames(&frames, to, &mut stacked).map_err(|e| e.to_string())?;
            Ok(stacked)
        })
        .collect()
}

/// One camera frame of a request (`what` names it in errors), as HWC bytes of the camera's size.
fn frame(camera: &CameraInput, value: &Value, what: &str) -> Result<Vec<u8>, String> {
    let base64 = |key: &str| -> Result<Vec<u8>, String> {
        let text = value
            .get(key)
            .and_then(Value::as_str)
            .ok_or_else(|| format!("{what}.{key} must be a base64 string"))?;
        base64::engine::general_purpose::STANDARD
            .decode(text)
            .map_err(|e| format!("{what}.{key}: not base64 ({e})"))
    };
    let [h, w, c] = camera.frame;
    let wrong_size = |shape: [usize; 3]| {
        format!(
            "{what} is {}x{}x{}, camera `{}` was trained on {h}x{w}x{c} frames",
            shape[0], shape[1], shape[2], camera.name
        )
    };
    if value.get("png").is_some() {
        let bound = [h, w].map(|v| u32::try_from(v).unwrap_or(u32::MAX));
        let decoded = images::decode_at_most(&base64("png")?, what, bound).map_err(|e| {
            format!(
                "{e} (camera `{}` was trained on {h}x{w}x{c} frames)",
                camera.name
            )
        })?;
        let shape = [decoded.height, decoded.width, decoded.channels].map(|v| v as usize);
        if shape != camera.frame {
            return Err(wrong_size(shape));
        }
        return Ok(decoded.pixels);
    }
    if value.get("bytes").is_none() {
        return Err(format!(
            "{what} must be {{\"png\": base64}} or {{\"shape\": [H, W, C], \"bytes\": base64}}"
        ));
    }
    let shape: Vec<usize> = value
        .get("shape")
        .and_then(Value::as_array)
        .map(|s| {
            s.iter()
                .filter_map(Value::as_u64)
                .map(|v| usize::try_from(v).unwrap_or(usize::MAX))
                .collect()
        })
        .unwrap_or_default();
    let shape: [usize; 3] = shape
        .try_into()
        .map_err(|_| format!("{what}.shape must be [height, width, channels]"))?;
    if shape != camera.frame {
        return Err(wrong_size(shape));
    }
    let pixels = base64("bytes")?;
    if pixels.len() != h * w * c {
        return Err(format!(
            "{what}.bytes holds {} bytes, its shape {shape:?} needs {}",
            pixels.len(),
            h * w * c
        ));
    }
    Ok(pixels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::vision::EncoderKind;

    fn parts() -> Vec<ObsPart> {
        vec![ObsPart {
            name: "observation.state".into(),
            dim: 2,
            offset: 0,
        }]
    }

    fn camera() -> CameraInput {
        CameraInput {
            name: "observation.image".into(),
            frame: [4, 4, 3],
            encoder: EncoderKind::Small.config(4, 4, 3),
        }
    }

    #[test]
    fn requests_parse_by_rows_or_by_feature_and_pad_frames() {
        let (features, cameras) = (parts(), [camera()]);
        let inputs = Inputs {
            obs_horizon: 2,
            features: &features,
            cameras: &[],
        };
        let request = Request::parse(
            r#"{"id": "a", "obs": [[1, 2], [3, 4]], "seed": 9, "task": "go"}"#,
            &inputs,
        )
        .expect("parses");
        assert_eq!(request.id, json!("a"));
        assert_eq!(request.rows, vec![vec![1.0, 2.0], vec![3.0, 4.0]]);
        assert_eq!(
            (request.seed, request.task.as_deref()),
            (Some(9), Some("go"))
        );

        let seeing = Inputs {
            cameras: &cameras,
            ..inputs
        };
        let pixels: Vec<u8> = (0..48).collect();
        let png = images::encode_png(&pixels, 4, 4, 3).expect("png");
        let b64 = base64::engine::general_purpose::STANDARD.encode(&png);
        let line = json!({ "observation": [
            { "observation.state": [0.5, 0.25], "observation.image": { "png": b64 } }
        ] })
        .to_string();
        let request = Request::parse(&line, &seeing).expect("parses");
        assert_eq!(request.rows, vec![vec![0.5, 0.25]]);
        // One step for To 2: the frame twice.
        assert_eq!(request.frames, vec![[pixels.clone(), pixels].concat()]);
    }

    #[test]
    fn bad_requests_name_the_field_and_keep_the_id() {
        let (features, cameras) = (parts(), [camera()]);
        let inputs = Inputs {
            obs_horizon: 2,
            features: &features,
            cameras: &cameras,
        };
        let error = |line: &str| Request::parse(line, &inputs).expect_err(line);
        assert!(error("{").message.starts_with("not JSON"));
        let task = error(r#"{"id": 3, "obs": [[1, 2]], "task": 5}"#);
        assert_eq!(
            (task.id, task.message.as_str()),
            (json!(3), "`task` is not a string")
        );
        assert!(error(r#"{"obs": [[1, "x"]]}"#)
            .message
            .contains("obs[0] holds a non-number"));
        assert!(error(r#"{"obs": [[1, 2]]}"#)
            .message
            .contains("looks through cameras"));
        let big = images::encode_png(&[7u8; 8 * 8 * 3], 8, 8, 3).expect("png");
        let line = json!({ "observation": [{ "observation.state": [0, 0], "observation.image":
            { "png": base64::engine::general_purpose::STANDARD.encode(&big) } }] })
        .to_string();
        let message = error(&line).message;
        assert!(
            message.contains("observation[0].observation.image") && message.contains("4x4x3"),
            "{message}"
        );
        let line = json!({ "observation": [{ "observation.state": [0, 0], "observation.image":
            { "shape": [4, 4, 3], "bytes": "AAAA" } }] })
        .to_string();
        assert!(error(&line).message.contains("holds 3 bytes"));
    }

    #[test]
    fn a_line_over_the_bound_is_skipped_without_being_held() {
        let long = vec![b'x'; MAX_REQUEST_BYTES + 10];
        let input = [long.as_slice(), b"\n{}\n"].concat();
        let mut reader = std::io::Cursor::new(input);
        let mut line = Vec::new();
        assert_eq!(
            next_line(&mut reader, &mut line).expect("read"),
            Some(false)
        );
        assert!(line.is_empty());
        assert_eq!(next_line(&mut reader, &mut line).expect("read"), Some(true));
        assert_eq!(line, b"{}\n");
        assert_eq!(next_line(&mut reader, &mut line).expect("read"), None);
    }
}
