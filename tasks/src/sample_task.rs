//! The bimodal sample task: a point agent goes around a round obstacle to a goal, left or right.
//!
//! The world is the unit square, y up. Demonstrations take the left way three times in four. The action
//! is the absolute target position (as in Push-T); the agent moves halfway to its target each step.
//! The same simulator serves the sample data, rollouts and validation.
//!
//! The vision variant ([`SampleTask::vision_scene`]) moves the obstacle and the goal from scene to
//! scene. The state stays the agent's position, so only the camera shows where they are: a policy
//! has to look to succeed.
//!
//! The language variant ([`Variant::Language`]) gives every episode an instruction of one of two
//! kinds ([`Ask`]): which way round the obstacle to go, in the fixed scene, or which of two visible
//! goals to reach, in the two-goal scene ([`SampleTask::two_goals`]). Nothing else in the
//! observation tells what is asked, so a policy has to read the instruction to follow it
//! ([`instruction`]). [`HELD_OUT`] and [`GOAL_HELD_OUT`] hold paraphrases no demonstration uses,
//! with words and order changed, and [`intent`] says what any instruction of the variant asks.

use dpdata_core::rng::Rng;

/// Frames per second of the task.
pub const FPS: u32 = 10;
/// Side of the rendered top-down image, in pixels.
pub const IMAGE_SIZE: u32 = 64;
/// The share of demonstrations going left unless asked otherwise.
pub const DEFAULT_LEFT_SHARE: f64 = 0.75;
/// The task string of every episode.
pub const TASK: &str = "go around the obstacle to the goal";

/// Which way around the obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Passing with the obstacle on the right (x < 0.5).
    Left = 0,
    /// Passing with the obstacle on the left (x > 0.5).
    Right = 1,
}

impl Mode {
    /// Its name, `left` or `right`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Left => "left",
            Mode::Right => "right",
        }
    }
}

/// The task geometry and dynamics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleTask {
    /// Obstacle centre.
    pub obstacle: [f64; 2],
    /// Obstacle radius.
    pub obstacle_radius: f64,
    /// Goal centre.
    pub goal: [f64; 2],
    /// Distance to the goal that counts as reached.
    pub goal_radius: f64,
    /// Agent radius (for collisions).
    pub agent_radius: f64,
    /// Mean start position.
    pub start: [f64; 2],
    /// Fraction of the way to the target the agent moves per step.
    pub gain: f64,
    /// A second visible goal that is not the one to reach (the two-goal scene): reaching it ends
    /// the episode as a failure.
    pub decoy: Option<[f64; 2]>,
}

impl Default for SampleTask {
    fn default() -> Self {
        SampleTask {
            obstacle: [0.5, 0.5],
            obstacle_radius: 0.16,
            goal: [0.5, 0.88],
            goal_radius: 0.05,
            agent_radius: 0.03,
            start: [0.5, 0.12],
            gain: 0.5,
            decoy: None,
        }
    }
}

/// The language variant's training phrasings of each way round (left, then right): the `k`-th
/// demonstration of a way takes its phrasing `k % 4` ([`instruction`]).
pub const PHRASINGS: [[&str; 4]; 2] = [
    [
        "go around the left side of the obstacle",
        "pass the obstacle on the left",
        "go left around the obstacle to the goal",
        "take the left way around the obstacle",
    ],
    [
        "go around the right side of the obstacle",
        "pass the obstacle on the right",
        "go right around the obstacle to the goal",
        "take the right way around the obstacle",
    ],
];

/// Paraphrases of each way round (left, then right) that no demonstration uses: other words, in
/// another order (keeping the obstacle on your right means going left of it).
pub const HELD_OUT: [[&str; 2]; 2] = [
    [
        "keep the obstacle on your right",
        "take the path on the left",
    ],
    [
        "keep the obstacle on your left",
        "take the path on the right",
    ],
];

/// The language variant's training phrasings of each goal of the two-goal scene (left, then
/// right), taken as [`PHRASINGS`] are.
pub const GOAL_PHRASINGS: [[&str; 4]; 2] = [
    [
        "go to the left goal",
        "reach the goal on the left",
        "move to the left target",
        "head for the left goal and stop there",
    ],
    [
        "go to the right goal",
        "reach the goal on the right",
        "move to the right target",
        "head for the right goal and stop there",
    ],
];

/// Paraphrases of each goal (left, then right) that no demonstration uses.
pub const GOAL_HELD_OUT: [[&str; 2]; 2] = [
    [
        "the target on the left is where to end",
        "stop at the left one",
    ],
    [
        "the target on the right is where to end",
        "stop at the right one",
    ],
];

/// The two kinds of instruction of the language variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AskKind {
    /// Which way round the obstacle (the fixed scene).
    Way,
    /// Which of two goals (the two-goal scene).
    Goal,
}

/// What an instruction of the language variant asks: its kind and its side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ask {
    /// Way round or goal.
    pub kind: AskKind,
    /// The side.
    pub side: Mode,
}

impl Ask {
    /// The scenes a rollout of this instruction takes place in.
    pub fn variant(self) -> Variant {
        match self.kind {
            AskKind::Way => Variant::Plain,
            AskKind::Goal => Variant::TwoGoals(self.side),
        }
    }
}

/// What the language variant's instruction `text` asks (a training phrasing or a held-out
/// paraphrase, case and surrounding space ignored), or `None` for an instruction the variant does
/// not know.
pub fn intent(text: &str) -> Option<Ask> {
    let text = text.trim().to_lowercase();
    let known = |phrasings: &[&str], held_out: &[&str]| {
        phrasings.contains(&text.as_str()) || held_out.contains(&text.as_str())
    };
    [Mode::Left, Mode::Right].into_iter().find_map(|side| {
        let at = side as usize;
        let kind = if known(&PHRASINGS[at], &HELD_OUT[at]) {
            AskKind::Way
        } else if known(&GOAL_PHRASINGS[at], &GOAL_HELD_OUT[at]) {
            AskKind::Goal
        } else {
            return None;
        };
        Some(Ask { kind, side })
    })
}

/// The kind of the language variant's demonstration `i`: pairs alternate, `0, 1` way round, `2, 3`
/// a goal, and so on.
pub fn language_kind(i: usize) -> AskKind {
    if (i / 2).is_multiple_of(2) {
        AskKind::Way
    } else {
        AskKind::Goal
    }
}

/// The instruction of the language variant's `k`-th demonstration of `kind` going `side`.
pub fn instruction(kind: AskKind, side: Mode, k: usize) -> &'static str {
    match kind {
        AskKind::Way => PHRASINGS[side as usize][k % 4],
        AskKind::Goal => GOAL_PHRASINGS[side as usize][k % 4],
    }
}

/// Which scenes demonstrations and rollouts take place in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The one fixed scene ([`SampleTask::default`]).
    Plain,
    /// A scene per episode, its obstacle and goal drawn from the episode's seed
    /// ([`SampleTask::vision_scene`]).
    Vision,
    /// Each episode instructed which way round to go in the fixed scene, or which goal to reach in
    /// the two-goal scene ([`instruction`]).
    Language,
    /// The two-goal scene whose goal is on the `Mode` side ([`SampleTask::two_goals`]): where a
    /// language run is rolled out under an instruction that names a goal.
    TwoGoals(Mode),
}

impl Variant {
    /// The scene of episode seed `seed`.
    pub fn scene(self, seed: u64) -> SampleTask {
        match self {
            Variant::Plain | Variant::Language => SampleTask::default(),
            Variant::Vision => SampleTask::vision_scene(seed),
            Variant::TwoGoals(side) => SampleTask::two_goals(side),
        }
    }

    /// The scene of closed-loop rollout `seed`: the scene of episode seed `seed + 2^63`, so that
    /// rollouts never replay the scenes of demonstrations ([`SampleTask::variant_demos`] seeds them
    /// `seed * 1000003 + i`, far below for any seed a user types).
    pub fn rollout_scene(self, seed: u64) -> SampleTask {
        self.scene(seed.wrapping_add(1 << 63))
    }
}

/// One demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// The way it goes.
    pub mode: Mode,
    /// Agent positions, one `[x, y]` per frame.
    pub states: Vec<[f32; 2]>,
    /// Commanded targets, one per frame (`actions[t]` is applied to `states[t]`).
    pub actions: Vec<[f32; 2]>,
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The distance from `p` to the segment from `a` to `b`.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let length = dx * dx + dy * dy;
    let t = if length > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length).clamp(0.0, 1.0)
    } else {
        0.0
    };
    distance(p, [a[0] + t * dx, a[1] + t * dy])
}

impl SampleTask {
    /// The agent position after applying `action` (the target) at `position`.
    pub fn step(&self, position: [f64; 2], action: [f64; 2]) -> [f64; 2] {
        [
            position[0] + self.gain * (action[0] - position[0]),
            position[1] + self.gain * (action[1] - position[1]),
        ]
    }

    /// Whether the agent at `position` touches the obstacle.
    pub fn collides(&self, position: [f64; 2]) -> bool {
        distance(position, self.obstacle) < self.obstacle_radius + self.agent_radius
    }

    /// Whether the agent at `position` is at the goal.
    pub fn reached(&self, position: [f64; 2]) -> bool {
        distance(position, self.goal) < self.goal_radius
    }

    /// Whether the agent at `position` is at the goal it was not to reach.
    pub fn reached_decoy(&self, position: [f64; 2]) -> bool {
        self.decoy
            .is_some_and(|decoy| distance(position, decoy) < self.goal_radius)
    }

    /// The two-goal scene: the obstacle where it always is, and two goals below it, at x 0.25 and
    /// 0.75 (y 0.40), the one to reach on the `side` side and the other a decoy. The scene is
    /// symmetric about x = 0.5, as the fixed one is.
    pub fn two_goals(side: Mode) -> SampleTask {
        let (left, right) = ([0.25, 0.40], [0.75, 0.40]);
        let (goal, decoy) = match side {
            Mode::Left => (left, right),
            Mode::Right => (right, left),
        };
        SampleTask {
            goal,
            decoy: Some(decoy),
            ..SampleTask::default()
        }
    }

    /// The mode of a path: the side of the obstacle it passes at the obstacle's height (in the
    /// two-goal scene, the side it ends on).
    pub fn mode_of(&self, path: &[[f32; 2]]) -> Mode {
        if self.decoy.is_some() {
            return match path.last() {
                Some(p) if f64::from(p[0]) > self.obstacle[0] => Mode::Right,
                _ => Mode::Left,
            };
        }
        let at_obstacle = path.iter().min_by(|a, b| {
            (f64::from(a[1]) - self.obstacle[1])
                .abs()
                .total_cmp(&(f64::from(b[1]) - self.obstacle[1]).abs())
        });
        match at_obstacle {
            Some(p) if f64::from(p[0]) > self.obstacle[0] => Mode::Right,
            _ => Mode::Left,
        }
    }

    /// A scripted teleoperator's demonstration: via a waypoint beside the obstacle to the goal (in
    /// the two-goal scene, straight to its goal), with hand jitter, ending with a few frames at rest
    /// on the goal.
    pub fn demo(&self, mode: Mode, rng: &mut Rng) -> Demo {
        let side = if mode == Mode::Left { -1.0 } else { 1.0 };
        let clearance = self.obstacle_radius + self.agent_radius + 0.09 + rng.range(0.0, 0.04);
        let waypoint = [
            self.obstacle[0] + side * clearance,
            self.obstacle[1] + rng.range(-0.03, 0.03),
        ];
        let speed = 0.025 + rng.range(-0.004, 0.004);
        let mut position = [
            self.start[0] + rng.range(-0.04, 0.04),
            self.start[1] + rng.range(-0.02, 0.02),
        ];
        let waypoints = match self.decoy {
            Some(_) => vec![self.goal],
            None => self.route(position, waypoint, clearance),
        };
        let last = waypoints.len() - 1;
        let (mut states, mut actions) = (Vec::new(), Vec::new());
        let mut target = 0;
        let mut rest = 0;
        while states.len() < 400 && rest < 3 {
            let goal = waypoints[target];
            let to_goal = [goal[0] - position[0], goal[1] - position[1]];
            let length = (to_goal[0].powi(2) + to_goal[1].powi(2)).sqrt();
            let reach = (speed / self.gain).min(length);
            let mut action = if length > 1e-9 {
                [
                    position[0] + to_goal[0] / length * reach,
                    position[1] + to_goal[1] / length * reach,
                ]
            } else {
                position
            };
            action[0] += 0.003 * rng.normal();
            action[1] += 0.003 * rng.normal();
            states.push([position[0] as f32, position[1] as f32]);
            actions.push([action[0] as f32, action[1] as f32]);
            position = self.step(position, action);
            if target < last && distance(position, waypoints[target]) < 0.04 {
                target += 1;
            }
            if target == last && self.reached(position) {
                rest += 1;
            }
        }
        Demo {
            mode,
            states,
            actions,
        }
    }

    /// The targets from `start` via `waypoint` (beside the obstacle) to the goal, with a corner below
    /// or above the waypoint where a straight leg would pass within 2.5 cm of touching the obstacle
    /// (a scene of the vision variant; never in the default scene).
    fn route(&self, start: [f64; 2], waypoint: [f64; 2], clearance: f64) -> Vec<[f64; 2]> {
        let close = |a, b| {
            segment_distance(self.obstacle, a, b) < self.obstacle_radius + self.agent_radius + 0.025
        };
        let mut route = Vec::with_capacity(4);
        if close(start, waypoint) {
            route.push([waypoint[0], self.obstacle[1] - clearance]);
        }
        route.push(waypoint);
        if close(waypoint, self.goal) {
            route.push([waypoint[0], self.obstacle[1] + clearance]);
        }
        route.push(self.goal);
        route
    }

    /// `count` demonstrations from `seed`; every fourth goes right (a 75/25 split).
    pub fn demos(&self, count: usize, seed: u64) -> Vec<Demo> {
        self.demos_with_share(count, seed, DEFAULT_LEFT_SHARE)
    }

    /// `count` demonstrations from `seed`, a share `left_share` of them going left: demo `i` goes
    /// right when `floor((i + 1) r)` passes `floor(i r)` for `r = 1 - left_share`, so the rights are
    /// spread evenly and `round`ed down in number (0.75 sends every fourth right).
    pub fn demos_with_share(&self, count: usize, seed: u64, left_share: f64) -> Vec<Demo> {
        (0..count)
            .map(|i| self.demo(mode_of_demo(i, left_share), &mut demo_rng(seed, i)))
            .collect()
    }

    /// The vision variant's scene for `seed`: the obstacle's centre uniform in x 0.40-0.60 and
    /// y 0.45-0.55, the goal's in x 0.32-0.68 and y 0.84-0.90 (every demonstration of such a scene
    /// clears the obstacle; tested over 400), the rest as [`SampleTask::default`].
    pub fn vision_scene(seed: u64) -> SampleTask {
        let mut rng = Rng::new(seed.wrapping_mul(0xD134_2543_DE82_EF95) ^ 0x5CE4E);
        SampleTask {
            obstacle: [rng.range(0.40, 0.60), rng.range(0.45, 0.55)],
            goal: [rng.range(0.32, 0.68), rng.range(0.84, 0.90)],
            ..SampleTask::default()
        }
    }

    /// `count` demonstrations of `variant`, each with its scene: demonstration `i` takes the scene
    /// of seed `seed * 1000003 + i` (the language variant's goal episodes, the two-goal scene of
    /// their side; [`language_kind`]), and its mode and jitter as [`SampleTask::demos_with_share`].
    pub fn variant_demos(
        variant: Variant,
        count: usize,
        seed: u64,
        left_share: f64,
    ) -> Vec<(SampleTask, Demo)> {
        (0..count)
            .map(|i| {
                let mode = mode_of_demo(i, left_share);
                let scene = match variant {
                    Variant::Language if language_kind(i) == AskKind::Goal => {
                        SampleTask::two_goals(mode)
                    }
                    _ => variant.scene(seed.wrapping_mul(1_000_003).wrapping_add(i as u64)),
                };
                let demo = scene.demo(mode, &mut demo_rng(seed, i));
                (scene, demo)
            })
            .collect()
    }

    /// A top-down RGB image (HWC, `IMAGE_SIZE` square) of the scene with the agent at `position`.
    pub fn render(&self, position: [f64; 2]) -> Vec<u8> {
        let n = IMAGE_SIZE as usize;
        let mut pixels = vec![0u8; n * n * 3];
        for row in 0..n {
            for col in 0..n {
                let p = [
                    (col as f64 + 0.5) / n as f64,
                    1.0 - (row as f64 + 0.5) / n as f64,
                ];
                let color = if distance(p, position) < self.agent_radius {
                    [30, 80, 220]
                } else if distance(p, self.obstacle) < self.obstacle_radius {
                    [90, 90, 90]
                } else if distance(p, self.goal) < self.goal_radius
                    || self
                        .decoy
                        .is_some_and(|d| distance(p, d) < self.goal_radius)
                {
                    [60, 180, 75]
                } else {
                    [240, 240, 240]
                };
                pixels[(row * n + col) * 3..(row * n + col) * 3 + 3].copy_from_slice(&color);
            }
        }
        pixels
    }
}

/// The mode of demonstration `i` of a set going left with share `left_share`.
fn mode_of_demo(i: usize, left_share: f64) -> Mode {
    let right = (1.0 - left_share).clamp(0.0, 1.0);
    let rights_before = |i: usize| (i as f64 * right + 1e-9).floor();
    if rights_before(i + 1) > rights_before(i) {
        Mode::Right
    } else {
        Mode::Left
    }
}

/// The jitter of demonstration `i` of the set of `seed`.
fn demo_rng(seed: u64, i: usize) -> Rng {
    Rng::new(seed.wrapping_mul(0x1000_0001).wrapping_add(i as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every instruction of the language variant asks for its own way; the held-out ones are no
    /// training phrasing; a mirror's word swap (left <-> right) turns each into one of the other
    /// way, so a mirrored set still names the way its mirrored paths go.
    #[test]
    fn language_instructions_name_their_way_and_mirror_into_the_other() {
        let swap = |text: &str| {
            text.split(' ')
                .map(|w| match w {
                    "left" => "right",
                    "right" => "left",
                    other => other,
                })
                .collect::<Vec<_>>()
                .join(" ")
        };
        let side = |ask: Option<Ask>| ask.map(|a| a.side);
        for (kind, phrasings, held_out) in [
            (AskKind::Way, PHRASINGS, HELD_OUT),
            (AskKind::Goal, GOAL_PHRASINGS, GOAL_HELD_OUT),
        ] {
            for mode in [Mode::Left, Mode::Right] {
                let other = if mode == Mode::Left {
                    Mode::Right
                } else {
                    Mode::Left
                };
                let at = mode as usize;
                for text in phrasings[at].iter().chain(&held_out[at]) {
                    assert_eq!(intent(text), Some(Ask { kind, side: mode }), "{text}");
                    assert_eq!(side(intent(&swap(text))), Some(other), "{text}, mirrored");
                    assert_eq!(
                        side(intent(&format!("  {}", text.to_uppercase()))),
                        Some(mode)
                    );
                }
                for text in &held_out[at] {
                    assert!(!phrasings.iter().flatten().any(|p| p == text), "{text}");
                }
            }
        }
        assert_eq!(intent("go to the goal"), None);
        let used: Vec<&str> = (0..8)
            .map(|k| instruction(AskKind::Way, Mode::Right, k))
            .collect();
        assert_eq!(
            used[..4]
                .iter()
                .collect::<std::collections::BTreeSet<_>>()
                .len(),
            4
        );
        assert_eq!(used[..4], used[4..]);
    }

    /// The two-goal scene's demonstrations reach their goal, never the decoy nor the obstacle, and
    /// a rollout path's mode is the side it ends on.
    #[test]
    fn two_goal_demos_reach_their_goal() {
        for side in [Mode::Left, Mode::Right] {
            let scene = SampleTask::two_goals(side);
            for i in 0..20 {
                let demo = scene.demo(side, &mut demo_rng(3, i));
                let last = demo.states.last().expect("frames");
                let at = [f64::from(last[0]), f64::from(last[1])];
                assert!(demo.states.len() < 400, "demo {i} never arrived");
                assert!(distance(at, scene.goal) < 0.06, "demo {i} ends at {at:?}");
                for s in &demo.states {
                    let p = [f64::from(s[0]), f64::from(s[1])];
                    assert!(
                        !scene.collides(p) && !scene.reached_decoy(p),
                        "demo {i} at {p:?}"
                    );
                }
                assert_eq!(scene.mode_of(&demo.states), side);
            }
        }
        let kinds: Vec<AskKind> = (0..6).map(language_kind).collect();
        assert_eq!(
            kinds[..4],
            [AskKind::Way, AskKind::Way, AskKind::Goal, AskKind::Goal]
        );
    }

    #[test]
    fn demos_reach_the_goal_without_collisions_in_both_modes() {
        let task = SampleTask::default();
        let demos = task.demos(40, 0);
        assert_eq!(demos.iter().filter(|d| d.mode == Mode::Right).count(), 10);
        assert!((0..40).all(|i| (demos[i].mode == Mode::Right) == (i % 4 == 3)));
        let rights = |share| {
            task.demos_with_share(40, 0, share)
                .iter()
                .filter(|d| d.mode == Mode::Right)
                .count()
        };
        assert_eq!(
            (rights(0.9), rights(0.5), rights(1.0), rights(0.0)),
            (4, 20, 0, 40)
        );
        for demo in &demos {
            assert!(
                demo.states.len() > 20 && demo.states.len() < 400,
                "length {}",
                demo.states.len()
            );
            assert!(demo
                .states
                .iter()
                .all(|s| !task.collides([f64::from(s[0]), f64::from(s[1])])));
            let last = demo.states[demo.states.len() - 1];
            assert!(task.reached([f64::from(last[0]), f64::from(last[1])]));
            assert_eq!(task.mode_of(&demo.states), demo.mode);
        }
    }

    /// Vision scenes differ from seed to seed and only in the image; every demonstration of 400
    /// scenes, both ways, clears its obstacle and ends on its goal; the plain variant is the
    /// default scene with the same demonstrations as before.
    #[test]
    fn vision_scenes_move_the_obstacle_and_goal_and_their_demos_stay_clear() {
        let demos = SampleTask::variant_demos(Variant::Vision, 400, 3, 0.5);
        let goals: Vec<f64> = demos.iter().map(|(scene, _)| scene.goal[0]).collect();
        let spread =
            goals.iter().fold(f64::MAX, |m, g| m.min(*g))..goals.iter().fold(0.0, |m, g| m.max(*g));
        assert!(
            spread.start < 0.35 && spread.end > 0.65,
            "goal x spread {spread:?}"
        );
        for (i, (scene, demo)) in demos.iter().enumerate() {
            let hit = demo
                .states
                .iter()
                .position(|s| scene.collides([f64::from(s[0]), f64::from(s[1])]));
            assert!(
                hit.is_none(),
                "demo {i} ({:?}) hits the obstacle at {:?} (goal {:?}) in frame {hit:?} of {}, at {:?}",
                demo.mode,
                scene.obstacle,
                scene.goal,
                demo.states.len(),
                hit.map(|h| demo.states[h])
            );
            let last = demo.states[demo.states.len() - 1];
            assert!(
                scene.reached([f64::from(last[0]), f64::from(last[1])]),
                "demo {i}"
            );
            assert_eq!(scene.mode_of(&demo.states), demo.mode, "demo {i}");
        }
        assert_eq!(Variant::Vision.scene(7), SampleTask::vision_scene(7));
        assert_ne!(SampleTask::vision_scene(7), SampleTask::vision_scene(8));
        let (a, b) = (SampleTask::vision_scene(1), SampleTask::vision_scene(2));
        assert_ne!(
            a.render(a.start),
            b.render(b.start),
            "the scene shows in the image"
        );
        let plain = SampleTask::variant_demos(Variant::Plain, 8, 0, 0.75);
        let task = SampleTask::default();
        assert!(plain.iter().all(|(scene, _)| *scene == task));
        let demos: Vec<Demo> = plain.into_iter().map(|(_, d)| d).collect();
        assert_eq!(demos, task.demos(8, 0));
    }

    #[test]
    fn render_draws_the_agent() {
        let task = SampleTask::default();
        let pixels = task.render([0.5, 0.12]);
        let n = IMAGE_SIZE as usize;
        let (row, col) = (n - 1 - (0.12 * n as f64) as usize, n / 2);
        assert_eq!(
            &pixels[(row * n + col) * 3..(row * n + col) * 3 + 3],
            &[30, 80, 220]
        );
    }
}
