//! The `huggingface` schema metadata key: the `datasets` feature types of every column.

use serde_json::{json, Map, Value};

use super::info::DEFAULT_COLUMNS;
use crate::episode::{DatasetSpec, FeatureShape};

/// `{"info": {"features": ...}}` as `datasets` >= 4 writes it (`List` with a `length`).
pub fn huggingface_metadata(spec: &DatasetSpec) -> String {
    let mut features = Map::new();
    for f in &spec.features {
        let entry = match f.shape {
            FeatureShape::Vector { dim: 1 } => json!({ "dtype": "float32", "_type": "Value" }),
            FeatureShape::Vector { dim } => {
                json!({ "feature": { "dtype": "float32", "_type": "Value" }, "length": dim, "_type": "List" })
            }
            FeatureShape::Image { .. } => json!({ "_type": "Image" }),
        };
        features.insert(f.name.clone(), entry);
    }
    for (name, dtype) in DEFAULT_COLUMNS {
        features.insert(name.into(), json!({ "dtype": dtype, "_type": "Value" }));
    }
    json!({ "info": { "features": Value::Object(features) } }).to_string()
}
