//! Batch steps with arbitrary action arrays (any length, any i64) and resets with arbitrary
//! seeds: an error or a step, never a panic; a step keeps every observation finite.
#![no_main]
use std::sync::{Arc, Mutex, OnceLock};

use libfuzzer_sys::fuzz_target;
use savn_sim::batch::{Batch, EpisodeSource, ObsBuf};
use savn_sim::config::EnvConfig;
use savn_sim::episode::ClipPool;
use savn_sim::nav::NavGraph;
use savn_sim::resources::{ClipBank, SceneEntry};

const ENVS: usize = 4;

fn batch() -> &'static Mutex<Batch> {
    static B: OnceLock<Mutex<Batch>> = OnceLock::new();
    B.get_or_init(|| {
        let mut cfg = EnvConfig {
            num_threads: 1,
            max_steps: 50,
            sensors: vec!["pose".into()],
            ..EnvConfig::default()
        };
        cfg.scenes.train = 2.into();
        let scenes = cfg
            .scenes
            .build("train")
            .expect("scenes")
            .into_iter()
            .map(|s| {
                let graph = NavGraph::build(&s, &cfg.nav).expect("graph");
                Arc::new(SceneEntry { scene: s, graph })
            })
            .collect();
        let source = EpisodeSource::Sample(ClipPool::uniform(10, 4));
        let b = Batch::new(cfg, scenes, Arc::new(ClipBank::default()), source, ENVS);
        Mutex::new(b.expect("batch"))
    })
}

fuzz_target!(|data: &[u8]| {
    let mut b = batch().lock().unwrap_or_else(|e| e.into_inner());
    let words: Vec<i64> = data
        .chunks(8)
        .map(|c| {
            let mut w = [0u8; 8];
            w[..c.len()].copy_from_slice(c);
            i64::from_le_bytes(w)
        })
        .collect();
    match words.split_first() {
        Some((&seed, [])) => {
            let _ = b.reset(Some(seed as u64));
        }
        _ => {
            // Mostly valid actions (0..4) so episodes advance, with the raw words as they are
            // where the top bit of the first byte is set.
            let raw = data.first().is_some_and(|x| x & 0x80 != 0);
            let acts: Vec<i64> = if raw {
                words
            } else {
                words.iter().map(|w| w.rem_euclid(4)).collect()
            };
            if b.step(&acts).is_ok() {
                for o in b.observations() {
                    if let ObsBuf::F32(v) = o {
                        assert!(v.iter().all(|x| x.is_finite()));
                    }
                }
            }
        }
    }
});
