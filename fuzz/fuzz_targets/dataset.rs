//! Episode datasets (gzip or plain JSON): reading never panics, and an accepted dataset
//! survives a write and a read unchanged.
#![no_main]
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use savn_sim::episode::Dataset;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.json.gz");
    if let Ok(ds) = Dataset::from_bytes(data.to_vec(), path) {
        let bytes = ds.to_gzip().expect("an accepted dataset serialises");
        assert_eq!(
            Dataset::from_bytes(bytes, path).expect("and reads back"),
            ds
        );
    }
});
