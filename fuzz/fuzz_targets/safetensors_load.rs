//! Arbitrary bytes as a safetensors weights file: parsing and the checked load into a small model
//! must return an error or succeed, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rigel::nn::io::{assign_checked, parse_tensors};
use rigel::nn::Linear;
use rigel::rng::Rng;

fuzz_target!(|bytes: &[u8]| {
    let path = std::path::Path::new("fuzz-input.safetensors");
    if let Ok((stored, _)) = parse_tensors(bytes, path) {
        let model = Linear::new(2, 3, &mut Rng::new(0));
        let _ = assign_checked(&model, &stored, "", true, path);
    }
});
