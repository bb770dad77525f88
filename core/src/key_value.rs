//! The one parser of `KIND:KEY=VALUE,...` settings (`dpdata train --augment erase:p=0.5,...`):
//! the pairs, a number, a `LOW-HIGH` range and a byte. Errors are sentences naming the key; the
//! caller adds which flag they came from.

/// A setting whose value is out of its range: the key and what is wrong, which the caller places
/// (`--augment erase:...`, `steps[2].scale`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutOfRange {
    /// The key, as the setting spells it (`p`, `scale`).
    pub key: &'static str,
    /// What is wrong with its value.
    pub message: String,
}

impl OutOfRange {
    /// The value of `key` is out of range: `message` says how.
    pub fn new(key: &'static str, message: impl Into<String>) -> OutOfRange {
        OutOfRange {
            key,
            message: message.into(),
        }
    }
}

impl std::fmt::Display for OutOfRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}`: {}", self.key, self.message)
    }
}

impl std::error::Error for OutOfRange {}

/// A setting's `KEY=VALUE` pairs, in order.
pub type Pairs<'a> = Vec<(&'a str, &'a str)>;

/// The kind before the `:` and the `KEY=VALUE` pairs after it (blank ones skipped).
pub fn parse(text: &str) -> Result<(&str, Pairs<'_>), String> {
    let (kind, rest) = text.split_once(':').unwrap_or((text, ""));
    let pairs = rest
        .split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| {
            p.split_once('=')
                .map(|(k, v)| (k.trim(), v.trim()))
                .ok_or_else(|| format!("has `{p}` where KEY=VALUE belongs"))
        })
        .collect::<Result<_, _>>()?;
    Ok((kind.trim(), pairs))
}

/// `value` as a finite number.
pub fn number(key: &str, value: &str) -> Result<f64, String> {
    value
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("`{key}` must be a number, not `{value}`"))
}

/// `value` as `LOW-HIGH`.
pub fn range(key: &str, value: &str) -> Result<[f64; 2], String> {
    let (low, high) = value
        .split_once('-')
        .ok_or_else(|| format!("`{key}` must be LOW-HIGH, not `{value}`"))?;
    Ok([number(key, low)?, number(key, high)?])
}

/// `value` as a byte.
pub fn byte(key: &str, value: &str) -> Result<u8, String> {
    value
        .parse::<u8>()
        .map_err(|_| format!("`{key}` must be a byte 0-255, not `{value}`"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_numbers_ranges_and_bytes_parse_or_name_the_key() {
        let (kind, pairs) = parse("erase: p=0.5, scale=0.1-0.2,").expect("parse");
        assert_eq!(
            (kind, pairs),
            ("erase", vec![("p", "0.5"), ("scale", "0.1-0.2")])
        );
        assert_eq!(range("scale", "0.1-0.2"), Ok([0.1, 0.2]));
        assert_eq!(byte("value", "7"), Ok(7));
        assert!(parse("erase:p").expect_err("no =").contains("KEY=VALUE"));
        assert!(number("p", "inf").expect_err("not finite").contains("`p`"));
        assert!(range("scale", "0.5").expect_err("one").contains("LOW-HIGH"));
        assert!(byte("value", "256").expect_err("too big").contains("0-255"));
    }
}
