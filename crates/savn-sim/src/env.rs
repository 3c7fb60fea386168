//! One environment's state machine: reset from an episode, step with an action, reward
//! (DESIGN.md, Reward and metrics), termination on Stop or after `max_steps`, and the
//! per-episode metrics SR, SPL and SNA.

use crate::config::RewardConfig;
use crate::episode::Episode;
use crate::error::{Result, SimError};
use crate::nav::{NavGraph, Pose, MOVE_FORWARD, NUM_ACTIONS, STOP};

/// Metrics of a finished episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMetrics {
    /// 1 if the agent called Stop on the target node.
    pub success: f32,
    /// Success weighted by (geodesic start distance / max(path length, geodesic)).
    pub spl: f32,
    /// Success weighted by (optimal actions / max(actions taken, optimal)).
    pub sna: f32,
    /// Metres walked.
    pub path_length: f32,
    /// Actions taken, Stop included.
    pub num_actions: u32,
    /// Forward moves that were blocked.
    pub collisions: u32,
}

/// What one step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepResult {
    pub reward: f32,
    /// The episode ended by a Stop action.
    pub terminated: bool,
    /// The episode hit the step limit without a Stop.
    pub truncated: bool,
    /// The last forward move was blocked.
    pub collided: bool,
}

/// What `EnvState::snapshot` keeps: enough to continue an episode exactly.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSnapshot {
    pub scene_index: usize,
    pub episode: Episode,
    pub pose: Pose,
    pub step: u32,
    pub path_length: f64,
    pub collisions: u32,
    pub done: bool,
    pub metrics: EpisodeMetrics,
}

/// One environment.
#[derive(Clone, Debug)]
pub struct EnvState {
    pub scene_index: usize,
    pub episode: Episode,
    pub pose: Pose,
    /// Actions taken in this episode.
    pub step: u32,
    /// Geodesic distance (m) from every node to the target node.
    geodesic: Vec<f64>,
    pub path_length: f64,
    pub collisions: u32,
    pub done: bool,
    pub metrics: EpisodeMetrics,
}

impl EnvState {
    /// Starts `episode` in scene `scene_index` whose graph is `graph`.
    pub fn reset(scene_index: usize, graph: &NavGraph, episode: Episode) -> Result<EnvState> {
        let mut s = EnvState {
            scene_index,
            pose: episode.start,
            episode,
            step: 0,
            geodesic: Vec::new(),
            path_length: 0.0,
            collisions: 0,
            done: false,
            metrics: EpisodeMetrics::default(),
        };
        s.begin(scene_index, graph)?;
        Ok(s)
    }

    /// Restarts this env on a new episode, reusing its buffers.
    pub fn restart(
        &mut self,
        scene_index: usize,
        graph: &NavGraph,
        episode: Episode,
    ) -> Result<()> {
        self.pose = episode.start;
        self.episode = episode;
        self.begin(scene_index, graph)
    }

    fn begin(&mut self, scene_index: usize, graph: &NavGraph) -> Result<()> {
        let ep = &self.episode;
        ep.validate(graph)?;
        let goal = ep.target_source().node;
        self.geodesic.clear();
        self.geodesic.extend(graph.geodesic_from(goal));
        if !self.geodesic[ep.start.node as usize].is_finite() {
            return Err(SimError::Infeasible {
                scene: ep.scene_id.clone(),
                reason: format!(
                    "episode {}: target node {goal} unreachable from start node {}",
                    ep.episode_id, ep.start.node
                ),
            });
        }
        self.scene_index = scene_index;
        self.step = 0;
        self.path_length = 0.0;
        self.collisions = 0;
        self.done = false;
        self.metrics = EpisodeMetrics::default();
        Ok(())
    }

    /// The resumable part of this env's state (everything but the derived geodesic field).
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            scene_index: self.scene_index,
            episode: self.episode.clone(),
            pose: self.pose,
            step: self.step,
            path_length: self.path_length,
            collisions: self.collisions,
            done: self.done,
            metrics: self.metrics,
        }
    }

    /// Rebuilds a state from `snap` (as `snapshot` wrote it) in the scene whose graph is `graph`.
    pub fn from_snapshot(graph: &NavGraph, snap: EnvSnapshot) -> Result<EnvState> {
        if snap.pose.node as usize >= graph.num_nodes() || snap.pose.heading > 3 {
            return Err(SimError::Argument {
                field: "state.envs[].pose".into(),
                reason: format!(
                    "pose (node {}, heading {}) outside the scene's graph of {} nodes",
                    snap.pose.node,
                    snap.pose.heading,
                    graph.num_nodes()
                ),
            });
        }
        let mut s = EnvState::reset(snap.scene_index, graph, snap.episode)?;
        s.pose = snap.pose;
        s.step = snap.step;
        s.path_length = snap.path_length;
        s.collisions = snap.collisions;
        s.done = snap.done;
        s.metrics = snap.metrics;
        Ok(s)
    }

    /// Geodesic distance (m) from the agent to the target.
    pub fn distance_to_target(&self) -> f64 {
        self.geodesic[self.pose.node as usize]
    }

    /// Whether the agent stands on the target node (privileged; for perfect-stopping baselines).
    pub fn on_target(&self) -> bool {
        self.pose.node == self.episode.target_source().node
    }

    /// Applies one action.
    pub fn step(
        &mut self,
        graph: &NavGraph,
        action: u8,
        reward: &RewardConfig,
        max_steps: u32,
    ) -> Result<StepResult> {
        if self.done {
            return Err(SimError::Internal(
                "step on a finished episode (the batch resets it first)".into(),
            ));
        }
        if action >= NUM_ACTIONS {
            return Err(SimError::Action {
                reason: format!("expected an action in 0..{NUM_ACTIONS}, got {action}"),
            });
        }
        let before = self.distance_to_target();
        let mut r = reward.slack;
        let mut out = StepResult::default();
        self.step += 1;
        if action == STOP {
            out.terminated = true;
            if self.on_target() {
                r += reward.success;
                self.metrics.success = 1.0;
            }
        } else {
            let (pose, collided) = graph.apply(self.pose, action);
            if collided {
                self.collisions += 1;
                out.collided = true;
            } else if action == MOVE_FORWARD {
                self.path_length += graph.grid_size();
            }
            self.pose = pose;
            let after = self.distance_to_target();
            if after < before - 1e-9 {
                r += reward.progress;
            } else if after > before + 1e-9 {
                r -= reward.progress;
            }
            if self.step >= max_steps {
                out.truncated = true;
            }
        }
        out.reward = r as f32;
        if out.terminated || out.truncated {
            self.finish();
        }
        Ok(out)
    }

    fn finish(&mut self) {
        self.done = true;
        let m = &mut self.metrics;
        let ep = &self.episode;
        m.num_actions = self.step;
        m.collisions = self.collisions;
        m.path_length = self.path_length as f32;
        if m.success > 0.0 {
            let g = ep.geodesic_distance;
            m.spl = (g / self.path_length.max(g)).min(1.0) as f32;
            let opt = f64::from(ep.optimal_actions);
            m.sna = (opt / f64::from(self.step).max(opt)).min(1.0) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{sample_episode, ClipPool, EpisodeConfig};
    use crate::nav::{NavConfig, TURN_LEFT, TURN_RIGHT};
    use crate::scene::Scene;

    fn setup() -> (NavGraph, Episode) {
        let scene = Scene::shoebox(6.0, 5.0, 3.0, 0.2, 0.0).unwrap();
        let g = NavGraph::build(&scene, &NavConfig::default()).unwrap();
        let ep = sample_episode(
            &g,
            "shoebox",
            0,
            7,
            3,
            &EpisodeConfig::default(),
            &ClipPool::uniform(10, 4),
        )
        .unwrap();
        (g, ep)
    }

    /// Actions of an optimal plan in (node, heading) space, by BFS.
    fn optimal_plan(g: &NavGraph, start: Pose, goal: u32) -> Vec<u8> {
        use std::collections::{HashMap, VecDeque};
        let mut prev: HashMap<(u32, u8), ((u32, u8), u8)> = HashMap::new();
        let mut q = VecDeque::from([start]);
        let key = |p: Pose| (p.node, p.heading);
        prev.insert(key(start), (key(start), 255));
        while let Some(p) = q.pop_front() {
            if p.node == goal {
                let mut acts = vec![STOP];
                let mut k = key(p);
                while k != key(start) {
                    let (pk, a) = prev[&k];
                    acts.push(a);
                    k = pk;
                }
                acts.reverse();
                return acts;
            }
            for a in [MOVE_FORWARD, TURN_LEFT, TURN_RIGHT] {
                let (np, _) = g.apply(p, a);
                prev.entry(key(np)).or_insert_with(|| {
                    q.push_back(np);
                    (key(p), a)
                });
            }
        }
        panic!("unreachable goal");
    }

    #[test]
    fn optimal_plan_succeeds_with_full_spl_and_sna() {
        let (g, ep) = setup();
        let plan = optimal_plan(&g, ep.start, ep.target_source().node);
        assert_eq!(plan.len() as u32, ep.optimal_actions);
        let mut s = EnvState::reset(0, &g, ep.clone()).unwrap();
        let rc = RewardConfig::default();
        let mut total = 0.0f64;
        for (i, &a) in plan.iter().enumerate() {
            let r = s.step(&g, a, &rc, 500).unwrap();
            total += f64::from(r.reward);
            assert_eq!(r.terminated, i + 1 == plan.len());
        }
        assert!(s.done);
        assert_eq!(s.metrics.success, 1.0);
        assert!((s.metrics.spl - 1.0).abs() < 1e-6);
        assert!((s.metrics.sna - 1.0).abs() < 1e-6);
        // Every forward move of an optimal plan reduces the distance by one grid step.
        let forwards = plan.iter().filter(|&&a| a == MOVE_FORWARD).count() as f64;
        let expect = 10.0 + 0.25 * forwards - 0.01 * plan.len() as f64;
        assert!((total - expect).abs() < 1e-4, "{total} vs {expect}");
        assert!((s.metrics.path_length as f64 - ep.geodesic_distance).abs() < 1e-9);
    }

    #[test]
    fn stop_off_target_fails_and_truncation_at_limit() {
        let (g, ep) = setup();
        let rc = RewardConfig::default();
        let mut s = EnvState::reset(0, &g, ep.clone()).unwrap();
        assert!(!s.on_target());
        let r = s.step(&g, STOP, &rc, 500).unwrap();
        assert!(r.terminated && !r.truncated);
        assert_eq!(s.metrics.success, 0.0);
        assert_eq!(s.metrics.spl, 0.0);
        assert!((r.reward + 0.01).abs() < 1e-7);
        assert!(s.step(&g, STOP, &rc, 500).is_err());

        let mut s = EnvState::reset(0, &g, ep).unwrap();
        for i in 0..5 {
            let r = s.step(&g, TURN_RIGHT, &rc, 5).unwrap();
            assert_eq!(r.truncated, i == 4);
            assert!(!r.terminated);
        }
        assert!(s.done);
        assert_eq!(s.metrics.num_actions, 5);
    }

    #[test]
    fn collisions_counted_and_pose_unchanged() {
        let (g, mut ep) = setup();
        // Put the agent in the south-west corner node facing west (-x): a wall.
        let corner = g.nearest_node([0.0, 0.0]);
        ep.start = Pose {
            node: corner,
            heading: 1,
        };
        if ep.target_source().node == corner {
            ep.target = (ep.target + 1) % ep.sources.len() as u32;
        }
        let mut s = EnvState::reset(0, &g, ep).unwrap();
        let rc = RewardConfig::default();
        let r = s.step(&g, MOVE_FORWARD, &rc, 500).unwrap();
        assert!(r.collided);
        assert_eq!(s.pose.node, corner);
        assert_eq!(s.collisions, 1);
        assert!(
            (r.reward + 0.01).abs() < 1e-7,
            "no progress term on a collision"
        );
        assert!(s.step(&g, 9, &rc, 500).is_err());
    }
}
