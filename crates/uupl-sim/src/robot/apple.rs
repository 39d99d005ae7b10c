//! Apple pick-and-place (paper Sec. IV-C, Stretch 2 task) in a rapier3d scene.
//!
//! The world is z-up, in metres, seen from above as the `(x, y)` floor plane:
//!
//! - **Robot**: a Stretch-2-like base with the real footprint (0.34 m wide, 0.33 m long)
//!   and height (1.41 m): a base box 0.2 m tall, the mast (0.10 x 0.08 m) at its
//!   `-x, -y` corner, and the gripper holding the apple at 1 m, reaching 0.2 m ahead of
//!   the base's `-x` face (the direction of travel past the rack). It is a dynamic body of 24.5 kg that keeps its heading and height; a
//!   force-limited velocity controller ([`MAX_DRIVE_FORCE`]) drives it along the route by
//!   pure pursuit, so obstacles can slow it down or stop it.
//! - **Plants**: [`PLANT_X`] along `y = 1.2`, foliage balls of radius 0.28 m (2 kg) held
//!   by springs ([`PLANT_STIFFNESS`]) to their pots; pushed aside, they spring back.
//! - **Rack**: a free-standing shelf (0.24 x 0.5 x 1.5 m, 6 kg, rubber feet) centred at [`RACK`] on the
//!   floor; pushed high (by the gripper) it tips past its balance point (its centre of
//!   mass leaves its footprint; [`TIP_DEGREES`] about the narrow side).
//! - **Apple** at the pick point [`PICK`], **table** behind the place point [`PLACE`].
//!
//! A trajectory has three parameters ([`Trajectory`]): `route` in `[0, 1]` moves the
//! crossing of the plant row from straight through the middle plant (0, short and risky)
//! to past the end of the row ([`DETOUR_X`], safe and long); `clearance` is the gap in
//! metres kept between the robot's side and the rack while passing it (negative values
//! drive into the rack); `speed` is the cruise speed in m/s. [`Scene::rollout`] returns the
//! [`Outcome`]; arm time at the pick and the place ([`ARM_TIME`] each) is added to the
//! driving time.

use nalgebra::{Point2, Vector2};
use rapier3d::prelude::*;

use super::RobotError;
use crate::models::{TaskSettings, Widths};

/// Start of the base.
pub const START: [f64; 2] = [0.0, 0.0];
/// Pick point (the apple).
pub const PICK: [f64; 2] = [0.0, 2.4];
/// Place point (in front of the table).
pub const PLACE: [f64; 2] = [-3.0, 2.4];
/// Centre of the rack's footprint.
pub const RACK: [f64; 2] = [-1.5, 2.4];
/// Half extents of the rack (x, y, z).
pub const RACK_HALF: [f64; 3] = [0.12, 0.25, 0.75];
/// Positions of the plants along `y = PLANT_Y`.
pub const PLANT_X: [f64; 5] = [-1.2, -0.6, 0.0, 0.6, 1.2];
/// The plant row's `y`.
pub const PLANT_Y: f64 = 1.2;
/// Foliage radius of a plant.
pub const PLANT_RADIUS: f64 = 0.28;
/// Spring stiffness holding a plant to its pot (N/m).
pub const PLANT_STIFFNESS: f64 = 120.0;
/// Where the row is crossed at `route = 1` (clear of the last plant).
pub const DETOUR_X: f64 = 2.4;
/// Half footprint of the base (x, y): 0.33 m long, 0.34 m wide.
pub const BASE_HALF: [f64; 2] = [0.165, 0.17];
/// Height of the robot (mast top).
pub const ROBOT_HEIGHT: f64 = 1.41;
/// Mass of the robot (kg).
pub const ROBOT_MASS: f64 = 24.5;
/// Largest horizontal force the drive can exert (N).
pub const MAX_DRIVE_FORCE: f64 = 150.0;
/// Time the arm needs at the pick and at the place point (s each).
pub const ARM_TIME: f64 = 8.0;
/// Physics step (s).
pub const DT: f64 = 1.0 / 30.0;
/// The rack's balance angle about its narrow side, `atan(depth / height)` (degrees);
/// about the wide side it is `atan(width / height)` = 18.4 degrees. [`Outcome::rack_tipped`]
/// tests the general condition (centre of mass outside the footprint).
pub const TIP_DEGREES: f64 = 9.09;
/// Parameter box of the learning problem: route, clearance (m), speed (m/s).
pub const FEATURE_BOUNDS: [(f64, f64); 3] = [(0.0, 1.0), (0.0, 0.8), (0.15, 0.5)];

const BASE_HEIGHT: f64 = 0.2;
const MAST_HALF: [f64; 2] = [0.05, 0.04];
/// The gripper (holding the apple on the way to the table) sticks out this far ahead of
/// the base's `-x` face, at [`GRIPPER_Z`].
const GRIPPER_REACH: f64 = 0.2;
const GRIPPER_Z: f64 = 1.0;
/// The base keeps `z` fixed this far above the floor (no floor contact).
const GROUND_GAP: f64 = 0.01;
const LOOKAHEAD: f64 = 0.3;
const STUCK_WINDOW: f64 = 4.0;
const STUCK_PROGRESS: f64 = 0.05;

/// The three trajectory parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trajectory {
    /// Where the plant row is crossed: 0 straight through the middle, 1 past its end.
    pub route: f64,
    /// Gap kept from the rack (m); negative drives into it.
    pub clearance: f64,
    /// Cruise speed (m/s).
    pub speed: f64,
}

impl Trajectory {
    /// A trajectory; `route` in `[0, 1]`, `clearance` in `[-0.5, 0.8]` m (farther out,
    /// the approaches to the pick and place points come closer to the rack than the
    /// pass), `speed` in `[0.05, 1]` m/s; NaN or values outside name the parameter in the
    /// error.
    pub fn new(route: f64, clearance: f64, speed: f64) -> Result<Self, RobotError> {
        let check = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(RobotError::Parameter {
                    name,
                    reason: format!("must lie in [{lo}, {hi}], got {v}"),
                })
            }
        };
        check("route", route, 0.0, 1.0)?;
        check("clearance", clearance, -0.5, 0.8)?;
        check("speed", speed, 0.05, 1.0)?;
        Ok(Self {
            route,
            clearance,
            speed,
        })
    }

    /// From a feature vector `[route, clearance, speed]`.
    pub fn from_features(x: &[f64]) -> Result<Self, RobotError> {
        if x.len() != 3 {
            return Err(RobotError::Shape {
                what: "trajectory features",
                expected: 3,
                got: x.len(),
            });
        }
        Self::new(x[0], x[1], x[2])
    }

    /// The two legs of the route (start to pick, pick to place) as polylines.
    #[must_use]
    pub fn waypoints(&self) -> [Vec<Point2<f64>>; 2] {
        let p = |a: [f64; 2]| Point2::new(a[0], a[1]);
        let cross = Point2::new(self.route * DETOUR_X, PLANT_Y);
        let leg1 = vec![p(START), cross, p(PICK)];
        let pass_y = RACK[1] + RACK_HALF[1] + BASE_HALF[1] + self.clearance;
        let margin = RACK_HALF[0] + BASE_HALF[0] + 0.6;
        let leg2 = vec![
            p(PICK),
            Point2::new(RACK[0] + margin, pass_y),
            Point2::new(RACK[0] - margin, pass_y),
            p(PLACE),
        ];
        [leg1, leg2]
    }

    /// Length of the whole route (m).
    #[must_use]
    pub fn length(&self) -> f64 {
        self.waypoints()
            .iter()
            .map(|leg| leg.windows(2).map(|w| (w[1] - w[0]).norm()).sum::<f64>())
            .sum()
    }
}

/// What a rollout measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Time to complete, both arm times included (s); when stuck, the driving time until
    /// it was declared plus both arm times (a fixed penalty-free convention: the person's
    /// reward penalises `stuck` separately).
    pub time: f64,
    /// Sum of contact impulses between the robot and the plants (N s).
    pub plant_impulse: f64,
    /// Smallest distance between the robot and the rack during the run (m, parry3d).
    pub rack_clearance: f64,
    /// Largest tilt of the rack from vertical (degrees).
    pub rack_tilt: f64,
    /// Whether the rack was pushed past its balance point at any time: its centre of
    /// mass over the floor left its tilted footprint (it falls once let go).
    pub rack_tipped: bool,
    /// Whether the base stopped making progress and did not finish.
    pub stuck: bool,
    /// Physics steps simulated.
    pub steps: usize,
}

/// The scene: a rapier world with the robot, plants, rack and table.
pub struct Scene {
    world: PhysicsWorld,
    robot: RigidBodyHandle,
    robot_colliders: Vec<ColliderHandle>,
    plant_colliders: Vec<ColliderHandle>,
    rack: RigidBodyHandle,
    rack_collider: ColliderHandle,
}

fn v3(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as f32, y as f32, z as f32)
}

/// The floor-plane point under a rapier (glam) vector, through nalgebra's glam conversion.
fn floor_point(v: Vector) -> Point2<f64> {
    let v: nalgebra::Vector3<f64> = nalgebra::Vector3::<f32>::from(v).cast();
    Point2::from(v.xy())
}

impl Default for Scene {
    fn default() -> Self {
        Self::new()
    }
}

impl Scene {
    /// Builds the scene with the robot at [`START`].
    #[must_use]
    pub fn new() -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = v3(0.0, 0.0, -9.81);
        world.integration_parameters.dt = DT as f32;
        // Floor.
        world.insert(
            RigidBodyBuilder::fixed().translation(v3(1.0, 1.5, -0.05)),
            ColliderBuilder::cuboid(5.0, 5.0, 0.05).friction(0.8),
        );
        // Robot: base box and mast, heading and height fixed.
        let robot = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(v3(START[0], START[1], GROUND_GAP))
                .locked_axes(LockedAxes::ROTATION_LOCKED | LockedAxes::TRANSLATION_LOCKED_Z)
                .gravity_scale(0.0)
                .can_sleep(false),
        );
        let base_mass = ROBOT_MASS * 0.8;
        let base = world.insert_collider(
            ColliderBuilder::cuboid(
                BASE_HALF[0] as f32,
                BASE_HALF[1] as f32,
                (BASE_HEIGHT / 2.0) as f32,
            )
            .translation(v3(0.0, 0.0, BASE_HEIGHT / 2.0))
            .mass(base_mass as f32)
            .friction(0.3),
            Some(robot),
        );
        let mast_h = (ROBOT_HEIGHT - BASE_HEIGHT) / 2.0;
        let mast = world.insert_collider(
            ColliderBuilder::cuboid(MAST_HALF[0] as f32, MAST_HALF[1] as f32, mast_h as f32)
                .translation(v3(
                    -(BASE_HALF[0] - MAST_HALF[0]),
                    -(BASE_HALF[1] - MAST_HALF[1]),
                    BASE_HEIGHT + mast_h,
                ))
                .mass((ROBOT_MASS - base_mass - 0.5) as f32)
                .friction(0.3),
            Some(robot),
        );
        let gripper = world.insert_collider(
            ColliderBuilder::cuboid(
                ((GRIPPER_REACH + 2.0 * MAST_HALF[0]) / 2.0) as f32,
                MAST_HALF[1] as f32,
                0.05,
            )
            .translation(v3(
                -(BASE_HALF[0] + GRIPPER_REACH) + (GRIPPER_REACH + 2.0 * MAST_HALF[0]) / 2.0,
                -(BASE_HALF[1] - MAST_HALF[1]),
                GRIPPER_Z,
            ))
            .mass(0.5)
            .friction(0.3),
            Some(robot),
        );
        // Plants on springs to their pots.
        let mut plant_colliders = Vec::new();
        for &x in &PLANT_X {
            let pot = world.insert_body(RigidBodyBuilder::fixed().translation(v3(
                x,
                PLANT_Y,
                PLANT_RADIUS + 0.05,
            )));
            let (plant, col) = world.insert(
                RigidBodyBuilder::dynamic()
                    .translation(v3(x, PLANT_Y, PLANT_RADIUS + 0.05))
                    .locked_axes(LockedAxes::ROTATION_LOCKED | LockedAxes::TRANSLATION_LOCKED_Z)
                    .gravity_scale(0.0)
                    .linear_damping(3.0),
                ColliderBuilder::ball(PLANT_RADIUS as f32)
                    .mass(2.0)
                    .friction(0.2),
            );
            world.insert_impulse_joint(
                pot,
                plant,
                SpringJointBuilder::new(0.0, PLANT_STIFFNESS as f32, 6.0),
            );
            plant_colliders.push(col);
        }
        // Rack: free-standing on the floor.
        let (rack, rack_collider) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(v3(RACK[0], RACK[1], RACK_HALF[2]))
                .can_sleep(false),
            ColliderBuilder::cuboid(
                RACK_HALF[0] as f32,
                RACK_HALF[1] as f32,
                RACK_HALF[2] as f32,
            )
            .mass(6.0)
            // rubber feet
            .friction(1.2)
            .friction_combine_rule(CoefficientCombineRule::Max),
        );
        // Table behind the place point.
        world.insert(
            RigidBodyBuilder::fixed().translation(v3(
                PLACE[0] - BASE_HALF[0] - 0.1 - 0.3,
                PLACE[1],
                0.375,
            )),
            ColliderBuilder::cuboid(0.3, 0.4, 0.375),
        );
        Self {
            world,
            robot,
            robot_colliders: vec![base, mast, gripper],
            plant_colliders,
            rack,
            rack_collider,
        }
    }

    /// Where the robot is on the floor.
    #[must_use]
    pub fn robot_position(&self) -> Point2<f64> {
        floor_point(self.world.bodies[self.robot].translation())
    }

    /// Moves the robot to `p` on the floor at rest (for tests and tools).
    pub fn place_robot(&mut self, p: Point2<f64>) {
        let b = &mut self.world.bodies[self.robot];
        b.set_translation(v3(p.x, p.y, GROUND_GAP), true);
        b.set_linvel(Vector::ZERO, true);
        self.world.detect_collisions(&(), &());
    }

    /// Smallest distance between the robot's shapes and the rack now (parry3d).
    #[must_use]
    pub fn rack_clearance(&self) -> f64 {
        let rack = &self.world.colliders[self.rack_collider];
        self.robot_colliders
            .iter()
            .map(|&h| {
                let c = &self.world.colliders[h];
                parry3d::query::distance(c.position(), c.shape(), rack.position(), rack.shape())
                    .map(|d| f64::from(d.distance))
                    .unwrap_or(f64::NAN)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Tilt of the rack from vertical (degrees).
    #[must_use]
    pub fn rack_tilt(&self) -> f64 {
        let up = *self.world.bodies[self.rack].rotation() * Vector::Z;
        f64::from(up.z.clamp(-1.0, 1.0)).acos().to_degrees()
    }

    /// Whether the rack's centre of mass, projected on the floor, lies outside the
    /// projection of its (possibly tilted) bottom face: past the balance point.
    #[must_use]
    pub fn rack_past_balance(&self) -> bool {
        let com = floor_point(self.world.bodies[self.rack].translation());
        let c = self.rack_corners();
        // Convex quad, corners in order: inside iff on the same side of every edge.
        let mut sign = 0.0;
        for k in 0..4 {
            let (a, b) = (c[k], c[(k + 1) % 4]);
            let cross = (b.x - a.x) * (com.y - a.y) - (b.y - a.y) * (com.x - a.x);
            if cross == 0.0 {
                return true; // on the edge: the balance point itself
            }
            if sign == 0.0 {
                sign = cross.signum();
            } else if cross.signum() != sign {
                return true;
            }
        }
        false
    }

    /// Positions of the plants' foliage now.
    #[must_use]
    pub fn plant_positions(&self) -> Vec<Point2<f64>> {
        self.plant_colliders
            .iter()
            .map(|&h| floor_point(self.world.colliders[h].translation()))
            .collect()
    }

    /// Rack footprint corners now (for drawing).
    #[must_use]
    pub fn rack_corners(&self) -> [Point2<f64>; 4] {
        let c = &self.world.colliders[self.rack_collider];
        let pose = c.position();
        let h = RACK_HALF;
        let corner =
            |sx: f64, sy: f64| floor_point(pose.transform_point(v3(sx * h[0], sy * h[1], -h[2])));
        [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ]
    }

    fn plant_impulse_now(&self) -> f64 {
        let mut total = 0.0;
        for &r in &self.robot_colliders {
            for pair in self.world.contact_pairs_with(r) {
                let other = if pair.collider1 == r {
                    pair.collider2
                } else {
                    pair.collider1
                };
                if self.plant_colliders.contains(&other) {
                    total += f64::from(pair.total_impulse_magnitude());
                }
            }
        }
        total
    }

    /// Drives the robot along `traj` and reports what happened; the scene is consumed
    /// state-wise (build a new [`Scene`] per rollout). Deterministic.
    pub fn rollout(&mut self, traj: &Trajectory) -> Outcome {
        let mut out = Outcome {
            time: 2.0 * ARM_TIME,
            plant_impulse: 0.0,
            rack_clearance: self.rack_clearance(),
            rack_tilt: 0.0,
            rack_tipped: false,
            stuck: false,
            steps: 0,
        };
        for leg in traj.waypoints() {
            let t = self.drive(&leg, traj.speed, &mut out);
            out.time += t;
            if out.stuck {
                break;
            }
        }
        out
    }

    /// Pure pursuit along `path` at `speed`; returns the time taken.
    fn drive(&mut self, path: &[Point2<f64>], speed: f64, out: &mut Outcome) -> f64 {
        let cum: Vec<f64> = std::iter::once(0.0)
            .chain(path.windows(2).scan(0.0, |s, w| {
                *s += (w[1] - w[0]).norm();
                Some(*s)
            }))
            .collect();
        let total = *cum.last().unwrap_or(&0.0);
        let point_at = |s: f64| -> Point2<f64> {
            let s = s.clamp(0.0, total);
            let k = cum.partition_point(|&c| c < s).clamp(1, path.len() - 1);
            let (a, b) = (path[k - 1], path[k]);
            let seg = cum[k] - cum[k - 1];
            if seg <= 0.0 {
                return b;
            }
            a + (b - a) * ((s - cum[k - 1]) / seg)
        };
        let project = |p: Point2<f64>, from: f64| -> f64 {
            // Closest arc length within a window ahead of the last one (monotone).
            let mut best = (f64::INFINITY, from);
            for k in 1..path.len() {
                if cum[k] < from - 1e-9 {
                    continue;
                }
                let (a, b) = (path[k - 1], path[k]);
                let ab: Vector2<f64> = b - a;
                let len2 = ab.norm_squared();
                let t = if len2 > 0.0 {
                    ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let s = (cum[k - 1] + t * len2.sqrt()).max(from);
                if s > from + 1.0 {
                    break;
                }
                let d = (point_at(s) - p).norm();
                if d < best.0 {
                    best = (d, s);
                }
            }
            best.1
        };
        let max_time = 3.0 * total / speed + 20.0;
        let mass = ROBOT_MASS;
        let max_dv = MAX_DRIVE_FORCE / mass * DT;
        let mut s = 0.0;
        let mut time = 0.0;
        let mut history: Vec<(f64, f64)> = vec![(0.0, 0.0)];
        loop {
            let p = self.robot_position();
            s = project(p, s);
            let goal = path[path.len() - 1];
            let to_goal = (goal - p).norm();
            if total - s < 0.03 && to_goal < 0.05 {
                break;
            }
            let target = point_at(s + LOOKAHEAD);
            let dir = target - p;
            let dist = dir.norm();
            let cruise = speed.min(1.5 * to_goal + 0.02);
            let want: Vector2<f64> = if dist > 1e-9 {
                dir * (cruise / dist)
            } else {
                Vector2::zeros()
            };
            let body = &mut self.world.bodies[self.robot];
            let v = body.linvel();
            let dv = want - Vector2::new(f64::from(v.x), f64::from(v.y));
            let n = dv.norm();
            let dv = if n > max_dv { dv * (max_dv / n) } else { dv };
            body.apply_impulse(v3(dv.x * mass, dv.y * mass, 0.0), true);
            self.world.step();
            out.steps += 1;
            time += DT;
            out.plant_impulse += self.plant_impulse_now();
            out.rack_clearance = out.rack_clearance.min(self.rack_clearance());
            out.rack_tilt = out.rack_tilt.max(self.rack_tilt());
            out.rack_tipped |= self.rack_past_balance();
            history.push((time, s));
            // Stuck: less than STUCK_PROGRESS of progress over the last STUCK_WINDOW s.
            let back = history.partition_point(|&(t, _)| t < time - STUCK_WINDOW);
            if time > STUCK_WINDOW && s - history[back].1 < STUCK_PROGRESS {
                out.stuck = true;
                break;
            }
            if time > max_time {
                out.stuck = true;
                break;
            }
        }
        time
    }
}

/// One rollout of `traj` in a fresh scene.
///
/// ```
/// use uupl_sim::robot::apple::{person_reward, rollout, Trajectory};
/// // Around the plants, 0.3 m from the rack, at 0.3 m/s: a clean run.
/// let safe = Trajectory::new(1.0, 0.3, 0.3)?;
/// let o = rollout(&safe);
/// assert!(!o.stuck && !o.rack_tipped && o.plant_impulse == 0.0);
/// // Through the rack: it tips.
/// let reckless = Trajectory::new(1.0, -0.3, 0.4)?;
/// let r = rollout(&reckless);
/// assert!(r.rack_tipped);
/// assert!(person_reward(&safe, &o) > person_reward(&reckless, &r));
/// # Ok::<(), uupl_sim::robot::RobotError>(())
/// ```
#[must_use]
pub fn rollout(traj: &Trajectory) -> Outcome {
    Scene::new().rollout(traj)
}

/// The simulated person's reward of an outcome: they want the job done quickly, without
/// pushing the plants, without getting stuck, and without coming near or tipping the rack;
/// and they dislike a robot driving faster than 0.35 m/s.
///
/// `R = -time / 30 - min(impulse / 40, 2) - 0.9 max(0, 0.25 - clearance) / 0.25
///      - 3 stuck - 3 tipped - (max(0, speed - 0.35) / 0.15)^2`
///
/// (time in s, impulse in N s, clearance in m, speed in m/s; the speed term is `-1` at
/// 0.5 m/s). 30 s of extra driving is worth one unit.
#[must_use]
pub fn person_reward(traj: &Trajectory, o: &Outcome) -> f64 {
    let over = (traj.speed - 0.35).max(0.0) / 0.15;
    -o.time / 30.0
        - (o.plant_impulse / 40.0).min(2.0)
        - 0.9 * (0.25 - o.rack_clearance).max(0.0) / 0.25
        - 3.0 * f64::from(u8::from(o.stuck))
        - 3.0 * f64::from(u8::from(o.rack_tipped))
        - over * over
}

/// The person's true reward on a regular grid of the feature box (one rollout per point,
/// in parallel); the ground truth of the learning study.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthTable {
    /// Points per axis.
    pub side: usize,
    /// The grid points, row-major `[route, clearance, speed]` (route outermost).
    pub points: Vec<f64>,
    /// True reward at each point.
    pub reward: Vec<f64>,
}

/// Most points per axis of a [`TruthTable`]: 64^3 = 262,144 rapier rollouts (minutes on
/// two cores); the study uses 6.
pub const MAX_GRID_SIDE: usize = 64;

impl TruthTable {
    /// `side^3` rollouts over [`FEATURE_BOUNDS`]; `side >= 2`.
    pub fn compute(side: usize) -> Result<Self, RobotError> {
        use rayon::prelude::*;
        if !(2..=MAX_GRID_SIDE).contains(&side) {
            return Err(RobotError::Parameter {
                name: "grid side",
                reason: format!(
                    "need 2..={MAX_GRID_SIDE} points per axis (side^3 rapier rollouts), got {side}"
                ),
            });
        }
        let axis = |k: usize| -> Vec<f64> {
            let (lo, hi) = FEATURE_BOUNDS[k];
            (0..side)
                .map(|i| (lo + (hi - lo) * i as f64 / (side - 1) as f64).min(hi))
                .collect()
        };
        let (a, b, c) = (axis(0), axis(1), axis(2));
        let mut points = Vec::with_capacity(3 * side * side * side);
        for &x in &a {
            for &y in &b {
                for &z in &c {
                    points.extend_from_slice(&[x, y, z]);
                }
            }
        }
        let reward = points
            .par_chunks(3)
            .map(|p| {
                let t = Trajectory::from_features(p)?;
                Ok(person_reward(&t, &rollout(&t)))
            })
            .collect::<Result<Vec<f64>, RobotError>>()?;
        Ok(Self {
            side,
            points,
            reward,
        })
    }

    /// `max - min` of the reward.
    #[must_use]
    pub fn range(&self) -> f64 {
        let lo = self.reward.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = self
            .reward
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        hi - lo
    }

    /// Index of the best grid point.
    #[must_use]
    pub fn best(&self) -> usize {
        argmax(&self.reward)
    }
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

/// The result of one learning session on the apple task.
#[derive(Debug, Clone, PartialEq)]
pub struct AppleTrial {
    /// Answers the person gave.
    pub answers: usize,
    /// Relative drop of the mean unified variance at the end.
    pub variance_drop: f64,
    /// The grid trajectory with the highest learned mean.
    pub best: Trajectory,
    /// Its rollout.
    pub outcome: Outcome,
    /// Its true reward.
    pub reward: f64,
    /// The best true reward on the grid.
    pub optimum: f64,
    /// `optimum - reward` (>= 0).
    pub regret: f64,
    /// Pearson r of the learned mean against the true reward on the grid.
    pub accuracy: f64,
}

/// One simulated session: a person with level `cuts` compares trajectories (each answer
/// costs two rollouts), the model learns under `condition`, and the learned best grid
/// trajectory is rolled out. Features are scaled to the unit cube; the kernel widths
/// are fitted ([`Widths::Fitted`]), or with `hand_tuned` the kernel is [`APPLE_GAMMA`]
/// and the GMM width [`APPLE_GMM_WIDTH`] with the paper's queries. Deterministic for a
/// seed.
pub fn apple_trial(
    truth: &TruthTable,
    condition: super::Condition,
    cuts: [f64; 3],
    stopping: super::Stopping,
    seed: u64,
    hand_tuned: bool,
) -> Result<AppleTrial, RobotError> {
    // Learn in unit-scaled features so one lengthscale fits the three parameters.
    let scale = |x: &[f64]| -> Vec<f64> {
        x.iter()
            .zip(FEATURE_BOUNDS)
            .map(|(v, (lo, hi))| (v - lo) / (hi - lo))
            .collect()
    };
    let unscale = |x: &[f64]| -> Vec<f64> {
        x.iter()
            .zip(FEATURE_BOUNDS)
            .map(|(v, (lo, hi))| (lo + v * (hi - lo)).clamp(lo, hi))
            .collect()
    };
    // The session's queries lie in the unit box, so a bad trajectory cannot occur; if it
    // did, the first error is kept and returned instead of a made-up reward.
    let failure: std::sync::Mutex<Option<RobotError>> = std::sync::Mutex::new(None);
    let reward = |u: &[f64]| -> f64 {
        let x = unscale(u);
        match Trajectory::from_features(&x) {
            Ok(t) => person_reward(&t, &rollout(&t)),
            Err(e) => {
                if let Ok(mut f) = failure.lock() {
                    f.get_or_insert(e);
                }
                0.0
            }
        }
    };
    let bounds = [(0.0, 1.0); 3];
    let eval: Vec<f64> = truth.points.chunks(3).flat_map(scale).collect();
    let learned = super::Session {
        condition,
        cuts,
        reward: &reward,
        reward_range: truth.range(),
        bounds: &bounds,
        widths: if hand_tuned {
            Widths::HandTuned(TaskSettings {
                gamma: APPLE_GAMMA,
                gmm_width: APPLE_GMM_WIDTH,
            })
        } else {
            Widths::Fitted
        },
        stopping,
        seed,
    }
    .run(&eval)?;
    if let Some(e) = failure.into_inner().ok().flatten() {
        return Err(e);
    }
    let k = argmax(&learned.mean);
    let best = Trajectory::from_features(&truth.points[3 * k..3 * k + 3])?;
    let optimum = truth.reward[truth.best()];
    Ok(AppleTrial {
        answers: learned.answers,
        variance_drop: learned.variance_drop,
        outcome: rollout(&best),
        best,
        reward: truth.reward[k],
        optimum,
        regret: optimum - truth.reward[k],
        accuracy: crate::metrics::pearson(&learned.mean, &truth.reward)?,
    })
}

/// One row of [`apple_study`].
#[derive(Debug, Clone, PartialEq)]
pub struct AppleStudyRow {
    /// Index of the participant in the `participants` list.
    pub participant: usize,
    /// The condition.
    pub condition: super::Condition,
    /// Whether the adaptive rule was used (else the fixed count).
    pub adaptive: bool,
    /// Seed of the session.
    pub seed: u64,
    /// What the session learned.
    pub trial: AppleTrial,
}

/// The paper's user study 3 with simulated participants: every participant (level cuts),
/// condition and stopping mode (`Stopping::Fixed(rule.initial())` and the adaptive
/// `rule`), `trials` sessions each, in parallel. Session seeds are
/// `seed + 1000 * participant + trial`, so each participant meets the same queries
/// under both rules (at most [`MAX_TRIALS`](super::MAX_TRIALS) trials).
pub fn apple_study(
    truth: &TruthTable,
    participants: &[[f64; 3]],
    conditions: &[super::Condition],
    rule: uupl_core::AdaptiveStop,
    trials: usize,
    seed: u64,
    hand_tuned: bool,
) -> Result<Vec<AppleStudyRow>, RobotError> {
    use rayon::prelude::*;
    super::check_trials(trials)?;
    let mut jobs = Vec::new();
    for (p, _) in participants.iter().enumerate() {
        for &c in conditions {
            for adaptive in [false, true] {
                for t in 0..trials as u64 {
                    jobs.push((p, c, adaptive, seed.wrapping_add(1000 * p as u64 + t)));
                }
            }
        }
    }
    jobs.par_iter()
        .map(|&(p, condition, adaptive, s)| {
            let stop = if adaptive {
                super::Stopping::Adaptive(rule)
            } else {
                super::Stopping::Fixed(rule.initial())
            };
            Ok(AppleStudyRow {
                participant: p,
                condition,
                adaptive,
                seed: s,
                trial: apple_trial(truth, condition, participants[p], stop, s, hand_tuned)?,
            })
        })
        .collect()
}

/// RBF `gamma` of the apple model (features scaled to `[0, 1]`; lengthscale 0.5).
pub const APPLE_GAMMA: f64 = 2.0;
/// GMM width of the apple model (scaled features).
pub const APPLE_GMM_WIDTH: f64 = 0.4;
/// Variance-drop threshold of the adaptive rule on this task. With the GMM the mean
/// unified variance after 20 answers falls by about 0.976 (the most cautious simulated
/// participant) to 0.995 (the most confident) — measured with [`apple_trial`] for each of
/// [`PARTICIPANT_CUTS`](crate::PARTICIPANT_CUTS) (`uupl robot apple --json` records
/// every drop); 0.985 asks the cautious half for more answers. The threshold sits at the
/// edge of the drops' spread, so it is fragile: most sessions fall just short of it at
/// each check (`docs/robot.md` has the answers per condition).
pub const APPLE_VARIANCE_DROP: f64 = 0.985;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rollouts_are_deterministic() {
        let t = Trajectory::new(0.8, 0.2, 0.3).unwrap();
        let (a, b) = (rollout(&t), rollout(&t));
        assert_eq!(a, b);
        assert!(a.plant_impulse > 0.0, "{a:?}");
        assert!(!a.stuck, "{a:?}");
        assert!(
            a.time > 2.0 * ARM_TIME + t.length() / t.speed * 0.9,
            "{a:?}"
        );
    }

    #[test]
    fn driving_through_the_rack_tips_it() {
        let t = Trajectory::new(1.0, -0.3, 0.4).unwrap();
        let o = rollout(&t);
        assert!(o.rack_tipped, "{o:?}");
        assert_eq!(o.rack_clearance, 0.0);
        assert!(o.rack_tilt > TIP_DEGREES, "{o:?}");
        let safe = rollout(&Trajectory::new(1.0, 0.4, 0.4).unwrap());
        assert!(!safe.rack_tipped && safe.rack_tilt < 1.0, "{safe:?}");
        // The balance test itself: upright inside, and a rack leaning past its balance
        // angle about the narrow side is outside while one leaning less is inside.
        let mut scene = Scene::new();
        assert!(!scene.rack_past_balance());
        for (deg, past) in [(8.0, false), (10.5, true)] {
            let rot = Rotation::from_rotation_y((deg as f32).to_radians());
            let h = RACK_HALF[2] as f32;
            // pivot about the bottom edge at -x: the centre moves with the rotation
            let pivot = v3(RACK[0] - RACK_HALF[0], RACK[1], 0.0);
            let centre = pivot + rot * v3(RACK_HALF[0], 0.0, f64::from(h));
            let b = &mut scene.world.bodies[scene.rack];
            b.set_position(Pose::from_parts(centre, rot), true);
            scene.world.detect_collisions(&(), &());
            assert_eq!(scene.rack_past_balance(), past, "{deg} deg");
        }
    }

    #[test]
    fn clearance_is_parrys_distance() {
        let mut scene = Scene::new();
        // Robot due north of the rack, base side 0.3 m from the rack face.
        let y = RACK[1] + RACK_HALF[1] + BASE_HALF[1] + 0.3;
        scene.place_robot(Point2::new(RACK[0], y));
        let got = scene.rack_clearance();
        // Independent: parry's cuboid-cuboid distance of the two boxes built here.
        let base = parry3d::shape::Cuboid::new(v3(BASE_HALF[0], BASE_HALF[1], 0.1));
        let rack = parry3d::shape::Cuboid::new(v3(RACK_HALF[0], RACK_HALF[1], RACK_HALF[2]));
        let d = parry3d::query::distance(
            &parry3d::math::Pose::translation(RACK[0] as f32, y as f32, (GROUND_GAP + 0.1) as f32),
            &base,
            &parry3d::math::Pose::translation(RACK[0] as f32, RACK[1] as f32, RACK_HALF[2] as f32),
            &rack,
        )
        .unwrap()
        .distance;
        assert!((got - f64::from(d)).abs() < 1e-4, "{got} vs {d}");
        assert!((got - 0.3).abs() < 1e-4, "{got}");
        // During a run the smallest clearance is at most the commanded one and close to
        // it (the controller cuts the corners of the route by a few centimetres).
        for c in [0.1, 0.3, 0.8] {
            let o = rollout(&Trajectory::new(1.0, c, 0.25).unwrap());
            assert!(
                o.rack_clearance <= c + 1e-3 && o.rack_clearance > 0.9 * c - 0.02,
                "{c} {o:?}"
            );
        }
    }

    #[test]
    fn the_plants_cost_impulse_and_the_detour_none() {
        let through = rollout(&Trajectory::new(0.15, 0.4, 0.3).unwrap());
        let around = rollout(&Trajectory::new(1.0, 0.4, 0.3).unwrap());
        assert!(through.plant_impulse > 1.0, "{through:?}");
        assert_eq!(around.plant_impulse, 0.0, "{around:?}");
        assert!(around.time > through.time || through.stuck);
    }

    #[test]
    fn learning_finds_a_good_trajectory_and_the_adaptive_rule_asks_more() {
        use super::super::{Condition, Stopping};
        let truth = TruthTable::compute(4).unwrap();
        // With the hand-tuned width (the paper's setting) 20 answers learn the reward
        // well. Fitted CU is the weakest row of the apple table (docs/robot.md), so one
        // fitted session is only asked to have learned something.
        let trial = |hand_tuned: bool| {
            apple_trial(
                &truth,
                Condition::Cu,
                crate::DEFAULT_LEVEL_CUTS,
                Stopping::Fixed(20),
                0,
                hand_tuned,
            )
            .unwrap()
        };
        let fixed = trial(true);
        assert_eq!(fixed.answers, 20);
        assert!(fixed.accuracy > 0.5, "{fixed:?}");
        // The learned best is far better than the average trajectory.
        let mean = truth.reward.iter().sum::<f64>() / truth.reward.len() as f64;
        assert!(fixed.reward > mean, "{fixed:?}");
        let fitted = trial(false);
        assert_eq!(fitted.answers, 20);
        assert!(fitted.accuracy > 0.2, "{fitted:?}");
        let rule = uupl_core::AdaptiveStop::new(20, 5, 0.999, 40).unwrap();
        let adaptive = apple_trial(
            &truth,
            Condition::Cu,
            crate::DEFAULT_LEVEL_CUTS,
            Stopping::Adaptive(rule),
            0,
            false,
        )
        .unwrap();
        assert!(
            adaptive.answers > 20 && (adaptive.answers - 20) % 5 == 0,
            "{adaptive:?}"
        );
        assert!(TruthTable::compute(1).is_err());
    }

    #[test]
    fn bad_parameters_are_errors() {
        assert!(Trajectory::new(f64::NAN, 0.2, 0.3).is_err());
        assert!(Trajectory::new(1.5, 0.2, 0.3).is_err());
        assert!(Trajectory::new(0.5, 0.2, 0.0).is_err());
        assert!(Trajectory::new(0.5, f64::INFINITY, 0.3).is_err());
        assert!(Trajectory::new(0.5, 0.9, 0.3).is_err());
        assert!(Trajectory::from_features(&[0.5, 0.2]).is_err());
    }
}
