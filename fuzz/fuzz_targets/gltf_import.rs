//! Fuzzes `rigel::asset::fuzzing::gltf` (external URIs resolved in `fuzz/base/`): any input gives an error
//! or an asset meeting the invariants.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(asset) = rigel::asset::fuzzing::gltf(data) {
        if let Err(violation) = rigel::asset::fuzzing::invariants(&asset) {
            panic!("{violation}");
        }
    }
});
