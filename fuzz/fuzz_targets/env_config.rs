//! The env config (the JSON the Python layer hands the core): parsing and checking never
//! panic, and an accepted config survives a round trip unchanged.
#![no_main]
use libfuzzer_sys::fuzz_target;
use savn_sim::config::EnvConfig;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cfg) = EnvConfig::from_json(text) {
        let again = EnvConfig::from_json(&cfg.to_json()).expect("a checked config reparses");
        assert_eq!(again, cfg);
    }
});
