//! Episode selections as a user writes them: `0,3,5-9`.

use std::str::FromStr;

use crate::{Error, Result};

/// A set of episode indices, in the order first written, without repeats.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeSelection(pub Vec<usize>);

impl FromStr for EpisodeSelection {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let mut episodes = Vec::new();
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let number = |s: &str| {
                s.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("`{item}` is not an episode index or a range such as 5-9"))
            };
            let (first, last) = match item.split_once('-') {
                Some((a, b)) => (number(a)?, number(b)?),
                None => (number(item)?, number(item)?),
            };
            if last < first {
                return Err(format!("`{item}`: the range runs backwards"));
            }
            for e in first..=last {
                if !episodes.contains(&e) {
                    episodes.push(e);
                }
            }
        }
        if episodes.is_empty() {
            return Err("no episodes given (for example 0,3,5-9)".into());
        }
        Ok(EpisodeSelection(episodes))
    }
}

impl EpisodeSelection {
    /// Checks every index against the dataset's episode indices (`available`), naming a missing one.
    pub fn check(&self, available: &[usize], dataset: &str) -> Result<()> {
        match self.0.iter().find(|e| !available.contains(e)) {
            Some(missing) => Err(Error::invalid(
                dataset,
                format!(
                    "has no episode {missing} (it has {} episodes{})",
                    available.len(),
                    match (available.first(), available.last()) {
                        (Some(a), Some(b)) => format!(", indices {a}..={b}"),
                        _ => String::new(),
                    }
                ),
            )),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_and_ranges_parse_in_order_without_repeats() {
        let s: EpisodeSelection = "0,3,5-9,3".parse().expect("parse");
        assert_eq!(s.0, vec![0, 3, 5, 6, 7, 8, 9]);
        assert_eq!("7".parse::<EpisodeSelection>().expect("one").0, vec![7]);
        assert!("9-5".parse::<EpisodeSelection>().is_err());
        assert!("x".parse::<EpisodeSelection>().is_err());
        assert!("".parse::<EpisodeSelection>().is_err());
        let err = s.check(&[0, 1, 2, 3, 4, 5], "data").expect_err("6 missing");
        assert_eq!(
            err.to_string(),
            "data: has no episode 6 (it has 6 episodes, indices 0..=5)"
        );
    }
}
