//! Fuzz target: the skeleton token decoder never panics, and whatever it accepts re-encodes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rigel::rig::tokenizer::fuzz_case;

fuzz_target!(|data: &[u8]| {
    let (tokenizer, tokens) = fuzz_case(data);
    if let Ok(skeleton) = tokenizer.decode(&tokens) {
        tokenizer.encode(&skeleton).expect("a decoded skeleton is a single tree within the joint limit");
    }
});
