//! The rig area: tokenizer fuzz-corpus replay, and (with real assets) tokenizer and metrics end to end.

use rigel::rig::tokenizer::fuzz_case;
use std::path::Path;

/// Every file of the decoder's fuzz corpus decodes without a panic; files named `valid_*` decode to a
/// skeleton that re-encodes to the same tokens (they are written in canonical order).
#[test]
fn skeleton_token_fuzz_corpus_replays() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus/skeleton_tokens"));
    let mut files = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let (tokenizer, tokens) = fuzz_case(&std::fs::read(&path).unwrap());
        let decoded = tokenizer.decode(&tokens);
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if name.starts_with("valid_") {
            let skeleton = decoded.unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(tokenizer.encode(&skeleton).unwrap().tokens, tokens, "{name}");
        } else {
            assert!(decoded.is_err(), "{name} should be rejected");
        }
        files += 1;
    }
    assert!(files >= 10, "corpus has {files} files");
}
