//! Entity paths (ARCHITECTURE.md, "Rerun entity paths") built from parts, so feature and dim names with `/`, spaces or
//! dots stay one part each.

use rerun::{EntityPath, EntityPathPart};

/// An entity path from unescaped parts.
pub fn path<S: AsRef<str>>(parts: &[S]) -> EntityPath {
    EntityPath::new(
        parts
            .iter()
            .map(|p| EntityPathPart::new(p.as_ref()))
            .collect(),
    )
}

/// The short name of a feature in entity paths: `observation.state` -> `state`,
/// `observation.images.top` -> `top`, `action` -> `action`.
pub fn short_name(feature: &str) -> &str {
    feature
        .strip_prefix("observation.images.")
        .or_else(|| feature.strip_prefix("observation."))
        .unwrap_or(feature)
}

/// The name of dim `index` of a feature: its entry in `names`, else the index.
pub fn dim_name(names: Option<&[String]>, index: usize) -> String {
    names
        .and_then(|n| n.get(index))
        .filter(|n| !n.is_empty())
        .cloned()
        .unwrap_or_else(|| index.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_names_shorten_and_parts_stay_whole() {
        assert_eq!(short_name("observation.state"), "state");
        assert_eq!(short_name("observation.images.cam_high"), "cam_high");
        assert_eq!(short_name("observation.image"), "image");
        assert_eq!(short_name("action"), "action");
        let p = path(&["episodes", "3", "state", "left/x"]);
        assert_eq!(p.len(), 4);
        assert_eq!(p.to_string(), "/episodes/3/state/left\\/x");
        let names = vec!["x".to_string(), String::new()];
        assert_eq!(dim_name(Some(&names), 0), "x");
        assert_eq!(dim_name(Some(&names), 1), "1");
        assert_eq!(dim_name(None, 2), "2");
    }
}
