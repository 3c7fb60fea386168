//! The occluded node pairs of `occluded_pairs_do_not_change_when_shifted_by_a_millimetre`
//! (tests/acoustics.rs: same scenes, sources, shifts and configuration) whose early energy (the
//! discrete arrivals) or total energy (with the ray-traced tail) changes by >= 1 dB when the
//! receiver moves 1-2 mm, both levels re the free field at 1 m, and per pair the paths whose
//! share of the early energy changes most (reflectors named from the source on; `direct0` the
//! direct or transmitted sound, `direct1` the diffracted path): what issue 9's "< 1 dB for
//! every pair" trips on.
//!
//! `cargo run --release -p savn-sim --example shift_pairs [SEED | FROM..TO]` (a range of
//! scene seeds beyond the test's 0..8 checks that the listing holds on scenes the test never saw)
use savn_sim::acoustics::engine::{SceneAcoustics, SourceTrace};
use savn_sim::acoustics::ism::{Image, ImageTree, Reflector};
use savn_sim::acoustics::paths::{direct_arrivals, Arrival, Geometry};
use savn_sim::acoustics::AudioConfig;
use savn_sim::episode::Source;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::scene::NUM_BANDS;

fn e(a: &Arrival) -> f64 {
    a.gain.iter().map(|g| g * g).sum::<f64>() / NUM_BANDS as f64
}

fn per_path(sa: &SceneAcoustics, tr: &SourceTrace, r: [f64; 3]) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    let mut d = Vec::new();
    direct_arrivals(&sa.geom, &tr.edges, r, &mut d);
    for (i, a) in d.iter().enumerate() {
        out.push((format!("direct{i}"), e(a)));
    }
    for k in 0..tr.tree.images.len() {
        let mut chain = vec![k];
        let mut c = tr.tree.images[k].parent;
        while c != u32::MAX {
            chain.push(c as usize);
            c = tr.tree.images[c as usize].parent;
        }
        chain.reverse();
        let images: Vec<Image> = chain
            .iter()
            .enumerate()
            .map(|(i, &m)| Image {
                pos: tr.tree.images[m].pos,
                refl: tr.tree.images[m].refl,
                parent: if i == 0 { u32::MAX } else { i as u32 - 1 },
                silent: tr.tree.images[m].silent,
            })
            .collect();
        let name: Vec<String> = images
            .iter()
            .map(|im| match im.refl {
                Reflector::Wall(j) => format!("W{j}"),
                Reflector::Floor => "F".into(),
                Reflector::Ceiling => "C".into(),
            })
            .collect();
        let n_im = images.len();
        let sub = ImageTree {
            source: tr.tree.source,
            images,
        };
        let mut a = Vec::new();
        sub.arrivals(&sa.geom, r, &mut a);
        let total: f64 = a.iter().map(e).sum();
        let par = ImageTree {
            source: tr.tree.source,
            images: sub.images[..n_im - 1].to_vec(),
        };
        let mut b = Vec::new();
        par.arrivals(&sa.geom, r, &mut b);
        let leaf = total - b.iter().map(e).sum::<f64>();
        if leaf.abs() > 0.0 {
            out.push((name.join("-"), leaf));
        }
    }
    out
}

fn main() {
    // The test's configuration: the discrete arrivals (early) and the ray-traced tail.
    let cfg = AudioConfig::default();
    // One seed of the test's eight, or a range of scene seeds ("8..24") past the test's.
    let usage = "usage: shift_pairs [SEED | FROM..TO]";
    let arg = std::env::args().nth(1);
    let (seeds, only): (std::ops::Range<u64>, Option<u64>) = match arg.as_deref() {
        Some(r) if r.contains("..") => {
            let (a, b) = r.split_once("..").expect(usage);
            (a.parse().expect(usage)..b.parse().expect(usage), None)
        }
        Some(s) => (0..8, Some(s.parse().expect(usage))),
        None => (0..8, None),
    };
    let mut next = savn_sim::util::xorshift_unit(0x9E37_79B9_7F4A_7C15);
    let (mut pairs, mut n1, mut n3, mut t1) = (0, 0, 0, 0);
    for seed in seeds {
        let kind = [LayoutKind::Apartment, LayoutKind::Hotel][(seed % 4 == 3) as usize];
        let scene = generate(kind, seed, "shift").unwrap();
        let graph = NavGraph::build(&scene, &NavConfig::default()).unwrap();
        let n = graph.num_nodes() as u32;
        let nodes: Vec<[f64; 3]> = (0..n)
            .map(|k| {
                let p = graph.position(k);
                [p[0], p[1], cfg.ear_height]
            })
            .collect();
        let shifted: Vec<[f64; 3]> = nodes
            .iter()
            .map(|p| {
                let (r, phi) = (0.001 + 0.001 * next(), std::f64::consts::TAU * next());
                [p[0] + r * phi.cos(), p[1] + r * phi.sin(), p[2]]
            })
            .collect();
        if only.is_some_and(|o| o != seed) {
            continue;
        }
        let receivers: Vec<[f64; 3]> = nodes.iter().chain(&shifted).copied().collect();
        let sa = SceneAcoustics::new(&scene, receivers);
        let g = Geometry::new(&scene);
        let mut crossed = Vec::new();
        for s in (0..n).step_by((n as usize / 6).max(1)) {
            let src = Source::on_node(&graph, s, 1.5, 0, 0).position;
            let tr = SourceTrace::new(&sa, &cfg, src).unwrap();
            for (k, &node) in nodes.iter().enumerate() {
                g.crossed_panels(src, node, &mut crossed);
                if crossed.is_empty() {
                    continue;
                }
                pairs += 1;
                let a = per_path(&sa, &tr, node);
                let b = per_path(&sa, &tr, shifted[k]);
                let (ea, eb): (f64, f64) =
                    (a.iter().map(|x| x.1).sum(), b.iter().map(|x| x.1).sum());
                let de = 10.0 * (eb / ea).log10();
                // The tail's energy at both receivers (band mean, as the arrivals').
                let tail = |i: usize| -> f64 {
                    tr.hist
                        .receiver(i)
                        .iter()
                        .map(|&v| f64::from(v))
                        .sum::<f64>()
                        / NUM_BANDS as f64
                };
                let (ta, tb) = (ea + tail(k), eb + tail(n as usize + k));
                let dt = 10.0 * (tb / ta).log10();
                t1 += usize::from(dt.abs() >= 1.0);
                if de.abs() < 1.0 && dt.abs() < 1.0 {
                    continue;
                }
                n1 += usize::from(de.abs() >= 1.0);
                n3 += usize::from(de.abs() >= 3.0);
                // Levels re the free field's energy at 1 m (1 in these units).
                println!(
                    "seed {seed} src {s} {:?} rcv {k} {:?} -> [{:.4}, {:.4}]: early {de:+.2} dB, total {dt:+.2} dB; early {:.1} dB, total {:.1} dB re 1 m; crossed {crossed:?}",
                    [src[0], src[1]], [node[0], node[1]], shifted[k][0], shifted[k][1],
                    10.0 * ea.log10(), 10.0 * ta.log10()
                );
                let mut names: Vec<&String> = a
                    .iter()
                    .map(|x| &x.0)
                    .chain(b.iter().map(|x| &x.0))
                    .collect();
                names.sort();
                names.dedup();
                let mut rows: Vec<(f64, String)> = names
                    .iter()
                    .map(|nm| {
                        let va = a.iter().find(|x| &x.0 == *nm).map_or(0.0, |x| x.1);
                        let vb = b.iter().find(|x| &x.0 == *nm).map_or(0.0, |x| x.1);
                        (
                            (vb - va).abs() / ea,
                            format!(
                                "   {nm:<14} {:>7.4} -> {:>7.4} (share of early)",
                                va / ea,
                                vb / ea
                            ),
                        )
                    })
                    .collect();
                rows.sort_by(|x, y| y.0.total_cmp(&x.0));
                for r in rows.iter().take(4).filter(|r| r.0 > 0.02) {
                    println!("{}", r.1);
                }
            }
        }
    }
    println!("{pairs} pairs, early >=1 dB {n1}, >=3 dB {n3}; total >=1 dB {t1}");
}
