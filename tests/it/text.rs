//! The frozen text encoders against their published cosines (to 1e-4) and against goldens written
//! by an independent numpy implementation (`text/python/make_goldens.py`); their bad inputs.

use std::path::{Path, PathBuf};

use dpdata_text::{cosine, EncoderKind, Error, TextEncoder};
use serde_json::Value;

use crate::common::{root, skip};

/// The installed encoder of `kind` (`make text-encoders`), or `None` after recording a skip. Under
/// CI, where `make test` installs both, a missing one fails the test.
pub fn encoder(test: &str, kind: EncoderKind) -> Option<TextEncoder> {
    match TextEncoder::open(kind) {
        Ok(encoder) => Some(encoder),
        Err(error @ Error::Missing { .. }) => {
            assert!(std::env::var_os("CI").is_none(), "{test}: {error}");
            skip(test, &error.to_string());
            None
        }
        Err(other) => panic!("{test}: {other}"),
    }
}

fn cosines(encoder: &TextEncoder, sentences: &[&str], pairs: &[(usize, usize)]) -> Vec<f32> {
    let texts: Vec<String> = sentences.iter().map(|s| s.to_string()).collect();
    let vectors = encoder.embed_all(&texts).expect("embed");
    pairs
        .iter()
        .map(|&(a, b)| cosine(&vectors[a].vector, &vectors[b].vector))
        .collect()
}

fn assert_close(what: &str, ours: &[f32], published: &[f32]) {
    for (o, p) in ours.iter().zip(published) {
        assert!(
            (o - p).abs() <= 1e-4,
            "{what}: {ours:?}, published {published:?}"
        );
    }
}

#[test]
fn minilm_reproduces_the_sentence_transformers_quickstart() {
    let Some(encoder) = encoder("minilm_quickstart", EncoderKind::MiniLm) else {
        return;
    };
    let sentences = [
        "The weather is lovely today.",
        "It's so sunny outside!",
        "He drove to the stadium.",
    ];
    let ours = cosines(&encoder, &sentences, &[(0, 1), (0, 2), (1, 2)]);
    assert_close("MiniLM", &ours, &[0.6660, 0.1046, 0.1411]);
    assert_eq!(encoder.info().dim, 384);
}

#[test]
fn wordllama_reproduces_its_readme() {
    let Some(encoder) = encoder("wordllama_readme", EncoderKind::WordLlama) else {
        return;
    };
    let sentences = [
        "Machine learning methods",
        "Introduction to neural networks",
        "Foundations of neural science",
        "Introduction to philosophy: logic",
        "Cooking delicious pasta at home",
    ];
    let ours = cosines(&encoder, &sentences, &[(0, 1), (0, 2), (0, 3), (0, 4)]);
    assert_close("wordllama", &ours, &[0.3414, 0.2115, 0.1067, 0.0045]);
    assert_eq!(encoder.info().dim, 256);
}

/// Every golden sentence's token ids equal, and its vector within 1e-5 of numpy's.
fn assert_golden(kind: EncoderKind, file: &str) {
    let Some(encoder) = encoder(file, kind) else {
        return;
    };
    let path = root().join("text/tests/goldens").join(file);
    let golden: Value =
        serde_json::from_slice(&std::fs::read(&path).expect("golden")).expect("golden JSON");
    assert_eq!(golden["weights_sha256"], kind.sha256());
    let sentences = golden["sentences"].as_array().expect("sentences");
    assert!(sentences.len() >= 5);
    let mut largest = 0.0f32;
    for (i, sentence) in sentences.iter().enumerate() {
        let text = sentence.as_str().expect("a sentence");
        let (ids, cut) = encoder.tokens(text).expect("tokens");
        assert_eq!(cut, None);
        let expected_ids: Vec<u32> = golden["token_ids"][i]
            .as_array()
            .expect("ids")
            .iter()
            .map(|v| v.as_u64().expect("id") as u32)
            .collect();
        assert_eq!(ids, expected_ids, "{text}");
        let ours = encoder.embed(text).expect("embed").vector;
        let theirs: Vec<f32> = golden["embeddings"][i]
            .as_array()
            .expect("vector")
            .iter()
            .map(|v| v.as_f64().expect("float") as f32)
            .collect();
        assert_eq!(ours.len(), kind.dim());
        let worst = ours
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{text}: max difference {worst}");
        largest = largest.max(worst);
    }
    println!(
        "{}: {} golden sentences, largest difference from numpy {largest:.1e}",
        kind.id(),
        sentences.len()
    );
}

#[test]
fn minilm_matches_the_numpy_golden() {
    assert_golden(EncoderKind::MiniLm, "minilm.json");
}

#[test]
fn wordllama_matches_the_numpy_golden() {
    assert_golden(EncoderKind::WordLlama, "wordllama.json");
}

#[test]
fn an_empty_instruction_is_refused_and_a_long_one_cut() {
    let Some(encoder) = encoder("empty_and_long_instructions", EncoderKind::MiniLm) else {
        return;
    };
    for empty in ["", "   \n"] {
        assert!(matches!(encoder.embed(empty), Err(Error::Empty)));
    }
    let long = "push the block to the left goal and then ".repeat(40);
    let embedded = encoder.embed(&long).expect("a long instruction embeds");
    assert_eq!(embedded.tokens, EncoderKind::MiniLm.max_tokens());
    assert!(embedded.truncated_from.expect("cut") > 256);
    let (ids, _) = encoder.tokens(&long).expect("tokens");
    assert_eq!(ids.last(), Some(&102), "ends with [SEP]");
}

/// A folder with the right file names but other weights.
fn impostor(dir: &Path, kind: EncoderKind) -> PathBuf {
    let folder = dir.join(kind.id());
    std::fs::create_dir_all(&folder).expect("mkdir");
    std::fs::write(folder.join(kind.weights_file()), b"not the weights").expect("weights");
    std::fs::write(folder.join("tokenizer.json"), b"{}").expect("tokenizer");
    folder
}

#[test]
fn a_missing_or_mismatched_folder_names_the_expected_sha() {
    let dir = tempfile::tempdir().expect("tempdir");
    for kind in [EncoderKind::MiniLm, EncoderKind::WordLlama] {
        let Err(missing) = TextEncoder::open_folder(kind, &dir.path().join("nowhere")) else {
            panic!("an empty folder opened");
        };
        let message = missing.to_string();
        assert!(matches!(missing, Error::Missing { .. }), "{message}");
        for needle in [kind.sha256(), "make text-encoders", kind.package()] {
            assert!(message.contains(needle), "lacks {needle}: {message}");
        }
        let Err(mismatch) = TextEncoder::open_folder(kind, &impostor(dir.path(), kind)) else {
            panic!("other weights opened");
        };
        let message = mismatch.to_string();
        assert!(matches!(mismatch, Error::Mismatch { .. }), "{message}");
        assert!(message.contains(kind.sha256()), "{message}");
    }
    assert!(matches!(
        EncoderKind::from_name("clip"),
        Err(Error::Unknown(name)) if name == "clip"
    ));
}

#[test]
fn dpdata_embed_prints_vectors_and_refuses_bad_input() {
    let test = "dpdata_embed_prints_vectors_and_refuses_bad_input";
    if encoder(test, EncoderKind::MiniLm).is_none() {
        return;
    }
    let texts = [
        "go around the left side of the obstacle",
        "take the path on the left",
    ];
    let report = crate::common::json(&crate::common::dpdata_ok(&[
        "embed", texts[0], texts[1], "--json",
    ]));
    assert_eq!(report["encoder"]["id"], "all-minilm-l6-v2");
    assert_eq!(report["encoder"]["sha256"], EncoderKind::MiniLm.sha256());
    let vectors: Vec<Vec<f32>> = report["instructions"]
        .as_array()
        .expect("instructions")
        .iter()
        .map(|item| {
            item["vector"]
                .as_array()
                .expect("vector")
                .iter()
                .map(|v| v.as_f64().expect("float") as f32)
                .collect()
        })
        .collect();
    assert_eq!(vectors.len(), 2);
    assert!(vectors.iter().all(|v| v.len() == 384));
    let pair = cosine(&vectors[0], &vectors[1]);
    assert!((0.3..0.99).contains(&pair), "{pair}");
    let text = crate::common::dpdata_ok(&["embed", texts[0], texts[1]]);
    assert!(text.contains(&format!("{pair:.4}")), "{text}");

    let empty = crate::common::dpdata(&["embed", "go left", " "]);
    assert_eq!(empty.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&empty.stderr).contains("empty instruction"));
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = std::process::Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(["embed", "go left", "--text-encoder", "wordllama"])
        .env("DPDATA_TEXT_ENCODER", dir.path())
        .output()
        .expect("run dpdata");
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert_eq!(missing.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(EncoderKind::WordLlama.sha256()), "{stderr}");
    assert!(stderr.contains("make text-encoders"), "{stderr}");
}
