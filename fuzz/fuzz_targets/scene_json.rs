//! Scene JSON: parsing and validation never panic, and a scene that validates builds its
//! navigation graph or says why not.
#![no_main]
use libfuzzer_sys::fuzz_target;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::scene::Scene;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(scene) = Scene::from_json(text, "<fuzz>") else {
        return;
    };
    // Small plans only, to keep executions fast; the size limits themselves are tested in
    // crates/savn-sim/tests/hardening.rs.
    if scene.floor_area() <= 400.0 && scene.walls.len() <= 64 {
        let _ = NavGraph::build(&scene, &NavConfig::default());
    }
});
