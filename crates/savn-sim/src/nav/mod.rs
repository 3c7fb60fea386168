//! The navigability graph: nodes on a square grid (default 0.5 m) where the agent's disc fits,
//! edges between 4-neighbours whose straight move is collision-free, poses, geodesic distances
//! and optimal action counts.
//!
//! Conventions (DESIGN.md): heading 0 faces +y (north); turning left adds 90 degrees, so
//! heading 1 faces -x (west), 2 faces -y (south), 3 faces +x (east). Nodes are numbered
//! 0..n in row-major order of their (x, y) cell (row = y index, then column = x index).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::scene::geom::{self, P2};
use crate::scene::Scene;

/// Actions of the agent.
pub const STOP: u8 = 0;
pub const MOVE_FORWARD: u8 = 1;
pub const TURN_LEFT: u8 = 2;
pub const TURN_RIGHT: u8 = 3;
pub const NUM_ACTIONS: u8 = 4;

/// Heading index -> angle in radians (0 faces +y, counter-clockwise positive).
pub fn heading_angle(h: u8) -> f64 {
    f64::from(h % 4) * std::f64::consts::FRAC_PI_2
}

/// Navigation parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavConfig {
    /// Grid spacing in metres.
    pub grid_size: f64,
    /// Radius of the agent's disc in metres.
    pub agent_radius: f64,
    /// Keep only the largest connected component (so every node is reachable from every other).
    pub largest_component: bool,
}

impl Default for NavConfig {
    fn default() -> Self {
        NavConfig {
            grid_size: 0.5,
            agent_radius: 0.15,
            largest_component: true,
        }
    }
}

impl NavConfig {
    pub fn check(&self) -> Result<()> {
        if !(self.grid_size.is_finite() && (0.05..=5.0).contains(&self.grid_size)) {
            return Err(SimError::config(
                "nav.grid_size",
                format!("expected metres in [0.05, 5], got {}", self.grid_size),
            ));
        }
        if !(self.agent_radius.is_finite()
            && self.agent_radius > 0.0
            && self.agent_radius < self.grid_size)
        {
            return Err(SimError::config(
                "nav.agent_radius",
                format!(
                    "expected metres in (0, grid_size = {}), got {}",
                    self.grid_size, self.agent_radius
                ),
            ));
        }
        Ok(())
    }
}

/// An agent pose: a node and a heading in {0, 1, 2, 3}.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Pose {
    pub node: u32,
    pub heading: u8,
}

/// The navigability graph of one scene.
#[derive(Clone, Debug)]
pub struct NavGraph {
    grid: f64,
    positions: Vec<P2>,
    /// Neighbour in each heading direction (u32::MAX = none).
    neighbors: Vec<[u32; 4]>,
}

pub const NONE: u32 = u32::MAX;

/// Most grid cells of one scene's graph (documented in docs/limits.md).
pub const MAX_GRID_CELLS: usize = 1 << 20;

impl NavGraph {
    /// Builds the graph of `scene` with the given parameters.
    pub fn build(scene: &Scene, cfg: &NavConfig) -> Result<NavGraph> {
        cfg.check()?;
        let g = cfg.grid_size;
        let r = cfg.agent_radius;
        let (lo, hi) = scene.bounds();
        let (cols_f, rows_f) = (
            ((hi[0] - lo[0]) / g).floor().max(0.0),
            ((hi[1] - lo[1]) / g).floor().max(0.0),
        );
        // Checked in floating point before any allocation (a 1e5 m room used to abort on a
        // 40 GB allocation); scenes are at most scene::MAX_EXTENT wide, so only a fine grid
        // over a large scene gets here.
        if cols_f * rows_f > MAX_GRID_CELLS as f64 {
            return Err(SimError::config(
                "nav.grid_size",
                format!(
                    "scene `{}` ({:.1} m x {:.1} m) at {g} m needs {cols_f} x {rows_f} grid cells; \
                     expected at most {MAX_GRID_CELLS} (use a coarser grid)",
                    scene.id,
                    hi[0] - lo[0],
                    hi[1] - lo[1]
                ),
            ));
        }
        let (cols, rows) = (cols_f as usize, rows_f as usize);
        let origin = lo;
        let centre = |c: usize, rw: usize| {
            [
                origin[0] + (c as f64 + 0.5) * g,
                origin[1] + (rw as f64 + 0.5) * g,
            ]
        };
        // Obstacles near a point: walls (full segments, including lintels don't matter for a
        // floor-level agent) and boxes.
        let fits = |p: P2| -> bool {
            if scene.room_at(p).is_none() {
                return false;
            }
            for w in &scene.walls {
                if geom::point_segment_dist(p, w.a, w.b) <= r {
                    return false;
                }
            }
            for b in &scene.boxes {
                let q = [
                    p[0].clamp(b.min[0], b.max[0]),
                    p[1].clamp(b.min[1], b.max[1]),
                ];
                if geom::dist(p, q) <= r {
                    return false;
                }
            }
            true
        };
        let clear = |a: P2, bpt: P2| -> bool {
            for w in &scene.walls {
                if geom::segment_segment_dist(a, bpt, w.a, w.b) <= r {
                    return false;
                }
            }
            for b in &scene.boxes {
                if geom::segment_rect_dist(a, bpt, b.min, b.max) <= r {
                    return false;
                }
            }
            true
        };
        let mut ok = vec![false; cols * rows];
        for rw in 0..rows {
            crate::util::check_interrupt()?;
            for c in 0..cols {
                ok[rw * cols + c] = fits(centre(c, rw));
            }
        }
        // Edges between fitting cells (east and north; the rest by symmetry).
        let mut east = vec![false; cols * rows];
        let mut north = vec![false; cols * rows];
        for rw in 0..rows {
            crate::util::check_interrupt()?;
            for c in 0..cols {
                let i = rw * cols + c;
                if !ok[i] {
                    continue;
                }
                if c + 1 < cols && ok[i + 1] {
                    east[i] = clear(centre(c, rw), centre(c + 1, rw));
                }
                if rw + 1 < rows && ok[i + cols] {
                    north[i] = clear(centre(c, rw), centre(c, rw + 1));
                }
            }
        }
        let cell_nbrs = |i: usize| -> [Option<usize>; 4] {
            let (c, rw) = (i % cols, i / cols);
            [
                (rw + 1 < rows && north[i]).then(|| i + cols),
                (c > 0 && east[i - 1]).then(|| i - 1),
                (rw > 0 && north[i - cols]).then(|| i - cols),
                (c + 1 < cols && east[i]).then(|| i + 1),
            ]
        };
        // Connected components over cells; keep the largest if asked (ties: lowest index).
        let mut keep = ok.clone();
        if cfg.largest_component {
            let mut comp = vec![usize::MAX; cols * rows];
            let mut best = (0usize, usize::MAX);
            let mut ncomp = 0;
            for s in 0..cols * rows {
                if !ok[s] || comp[s] != usize::MAX {
                    continue;
                }
                let mut size = 0;
                let mut q = VecDeque::from([s]);
                comp[s] = ncomp;
                while let Some(i) = q.pop_front() {
                    size += 1;
                    for j in cell_nbrs(i).into_iter().flatten() {
                        if comp[j] == usize::MAX {
                            comp[j] = ncomp;
                            q.push_back(j);
                        }
                    }
                }
                if size > best.0 {
                    best = (size, ncomp);
                }
                ncomp += 1;
            }
            for i in 0..cols * rows {
                keep[i] = ok[i] && comp[i] == best.1;
            }
        }
        let mut cell_to_node = vec![NONE; cols * rows];
        let mut positions = Vec::new();
        for (i, &kept) in keep.iter().enumerate().take(cols * rows) {
            if kept {
                cell_to_node[i] = positions.len() as u32;
                positions.push(centre(i % cols, i / cols));
            }
        }
        if positions.is_empty() {
            return Err(SimError::Infeasible {
                scene: scene.id.clone(),
                reason: format!(
                    "no navigable node: the agent (radius {r} m) fits nowhere on the {g} m grid"
                ),
            });
        }
        let mut neighbors = Vec::with_capacity(positions.len());
        for (i, &kept) in keep.iter().enumerate().take(cols * rows) {
            if kept {
                let nb = cell_nbrs(i);
                neighbors.push(std::array::from_fn(|h| {
                    nb[h].map_or(NONE, |j| cell_to_node[j])
                }));
            }
        }
        Ok(NavGraph {
            grid: g,
            positions,
            neighbors,
        })
    }

    pub fn num_nodes(&self) -> usize {
        self.positions.len()
    }
    pub fn grid_size(&self) -> f64 {
        self.grid
    }
    pub fn positions(&self) -> &[P2] {
        &self.positions
    }
    pub fn position(&self, node: u32) -> P2 {
        self.positions[node as usize]
    }
    /// Neighbour of `node` in heading direction `h`, if the move is free.
    pub fn neighbor(&self, node: u32, h: u8) -> Option<u32> {
        let n = self.neighbors[node as usize][(h % 4) as usize];
        (n != NONE).then_some(n)
    }
    /// Undirected edge list (i < j).
    pub fn edges(&self) -> Vec<(u32, u32)> {
        let mut e = Vec::new();
        for (i, nb) in self.neighbors.iter().enumerate() {
            for &j in nb {
                if j != NONE && (i as u32) < j {
                    e.push((i as u32, j));
                }
            }
        }
        e.sort_unstable();
        e
    }
    /// The navigable node nearest to `p` (Euclidean).
    pub fn nearest_node(&self, p: P2) -> u32 {
        let mut best = (f64::INFINITY, 0u32);
        for (i, q) in self.positions.iter().enumerate() {
            let d = geom::dist(p, *q);
            if d < best.0 {
                best = (d, i as u32);
            }
        }
        best.1
    }

    pub fn check_node(&self, node: u32, field: &str) -> Result<()> {
        if (node as usize) < self.num_nodes() {
            Ok(())
        } else {
            Err(SimError::argument(
                field,
                format!(
                    "expected a node id in [0, {}), got {node}",
                    self.num_nodes()
                ),
            ))
        }
    }

    /// Hop counts from `goal` to every node (u32::MAX = unreachable), by breadth-first search.
    pub fn hops_from(&self, goal: u32) -> Vec<u32> {
        let mut d = vec![u32::MAX; self.num_nodes()];
        let mut q = VecDeque::new();
        d[goal as usize] = 0;
        q.push_back(goal);
        while let Some(i) = q.pop_front() {
            let di = d[i as usize];
            for &j in &self.neighbors[i as usize] {
                if j != NONE && d[j as usize] == u32::MAX {
                    d[j as usize] = di + 1;
                    q.push_back(j);
                }
            }
        }
        d
    }

    /// Geodesic distances in metres from `goal` to every node (infinity = unreachable).
    pub fn geodesic_from(&self, goal: u32) -> Vec<f64> {
        self.hops_from(goal)
            .into_iter()
            .map(|h| {
                if h == u32::MAX {
                    f64::INFINITY
                } else {
                    f64::from(h) * self.grid
                }
            })
            .collect()
    }

    /// Minimum number of actions from `start` to reach `goal` (any heading) and call Stop:
    /// breadth-first search in (node, heading) space, where Forward, Left and Right each cost
    /// one action; `None` if unreachable.
    pub fn optimal_actions(&self, start: Pose, goal: u32) -> Option<u32> {
        let n = self.num_nodes();
        let idx = |p: Pose| p.node as usize * 4 + p.heading as usize;
        let mut d = vec![u32::MAX; n * 4];
        let mut q = VecDeque::new();
        d[idx(start)] = 0;
        q.push_back(start);
        while let Some(p) = q.pop_front() {
            let dp = d[idx(p)];
            if p.node == goal {
                return Some(dp + 1);
            }
            for a in [MOVE_FORWARD, TURN_LEFT, TURN_RIGHT] {
                let (np, _) = self.apply(p, a);
                if d[idx(np)] == u32::MAX {
                    d[idx(np)] = dp + 1;
                    q.push_back(np);
                }
            }
        }
        None
    }

    /// One action's effect: the new pose and whether a forward move collided.
    pub fn apply(&self, p: Pose, action: u8) -> (Pose, bool) {
        match action {
            MOVE_FORWARD => match self.neighbor(p.node, p.heading) {
                Some(n) => (
                    Pose {
                        node: n,
                        heading: p.heading,
                    },
                    false,
                ),
                None => (p, true),
            },
            TURN_LEFT => (
                Pose {
                    node: p.node,
                    heading: (p.heading + 1) % 4,
                },
                false,
            ),
            TURN_RIGHT => (
                Pose {
                    node: p.node,
                    heading: (p.heading + 3) % 4,
                },
                false,
            ),
            _ => (p, false),
        }
    }

    /// The nodes of one shortest path from `start` to `goal` (inclusive), if reachable.
    pub fn shortest_path(&self, start: u32, goal: u32) -> Option<Vec<u32>> {
        let d = self.hops_from(goal);
        if d[start as usize] == u32::MAX {
            return None;
        }
        let mut path = vec![start];
        let mut cur = start;
        while cur != goal {
            let next = self.neighbors[cur as usize]
                .iter()
                .copied()
                .filter(|&j| j != NONE)
                .min_by_key(|&j| (d[j as usize], j))?;
            path.push(next);
            cur = next;
        }
        Some(path)
    }
}
