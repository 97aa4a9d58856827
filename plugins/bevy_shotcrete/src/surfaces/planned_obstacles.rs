//! Obstacles whose poses are known ahead: a robot's links along its planned path, a machine that stands
//! still. With them the flight plan can work out a particle's whole flight past moving obstacles when it
//! leaves the nozzle, as it does past the surfaces.
//!
//! Each *mover* (a robot, or the obstacles that stand still) holds its colliders at one pose through each
//! *interval* of `interval_s` seconds of simulated time: the step whose middle falls in interval `n`
//! ([`MoverPlan::interval_of`]) meets the colliders at their pose for that interval (robots sample their
//! path at the interval's middle). For every interval the mover keeps each collider's pieces' boxes;
//! the exact test of a segment against a collider is the supplier's ([`PlannedCaster`], Rapier's shape
//! casts in `bevy_shotcrete_robot`), asked only where the segment's box overlaps one of the collider's
//! pieces in the step's interval. The step-by-step collision and the flight plan ask through the same
//! [`PlannedStep`], so the two find the same hits to the bit.
//!
//! The free-flight bound ([`PlannedObstacles::clear_until`]) bounds each piece's swept volume over a span
//! of intervals by the piece at the middle one widened by how far any point of the piece travels from it
//! (the sums of the corners' moves from interval to interval, kept as running totals, so any span's
//! figure is three reads). A look tries the flight's first four steps (`HEAD_STEPS`) apart from the rest, and
//! halves each part down to two steps; in each half only the pieces that came near in the whole are
//! tried again, each against its pose and travel in that half. A flight that leaves a carried nozzle is
//! near the nozzle head only in its first steps and moves away from the head faster than the head moves,
//! so it is tested against the links only in the steps it may spend near one of them, at the pose they
//! have then. Looks start from the pieces a region kept around alike flights may meet ([`NearbyPieces`]),
//! and so may the steps' tests ([`PlannedObstacles::at_near`]).

use std::sync::Arc;

use bevy::math::DVec3;

use crate::physics::geometry::Aabb;
use crate::surfaces::obstacle::{ObstacleCaster, ObstacleHit};
use crate::surfaces::surface::SurfaceIndex;

/// How far the pieces' boxes are widened beyond the shapes: the supplier's shapes are often single
/// precision (Rapier's), rounded by about 1e-7 of their distance from the origin.
pub const PLANNED_BOX_PAD_M: f64 = 1e-4;

/// The exact test of a segment against one planned collider.
pub trait PlannedCaster: Send + Sync {
    /// Where the segment `p0 -> p1` enters collider `collider` (its index in [`PlannedObstacles`], counted
    /// over the movers in order) at its pose in interval `interval` of its mover: the fraction of the
    /// segment in `[0, 1]` and the unit normal of the struck face, against the segment. A segment leaving
    /// the collider does not hit it.
    fn cast(&self, collider: u32, interval: u32, p0: DVec3, p1: DVec3) -> Option<(f64, DVec3)>;
}

/// A piece of a collider's shape in one interval: a box at a pose (its centre, its turn from the world
/// axes and its half extents).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlacedPiece {
    pub centre: DVec3,
    pub rotation: bevy::math::DQuat,
    pub half: DVec3,
}

/// A piece as the tests read it: its box in the world and its own axes, both widened by
/// [`PLANNED_BOX_PAD_M`].
#[derive(Clone, Copy, Debug, PartialEq)]
struct Piece {
    aabb: Aabb,
    centre: DVec3,
    axes: [DVec3; 3],
    half: DVec3,
}

impl Piece {
    fn new(p: &PlacedPiece) -> Self {
        let half = p.half.abs() + DVec3::splat(PLANNED_BOX_PAD_M);
        let axes = [p.rotation * DVec3::X, p.rotation * DVec3::Y, p.rotation * DVec3::Z];
        let reach = DVec3::new(
            half.dot(DVec3::new(axes[0].x, axes[1].x, axes[2].x).abs()),
            half.dot(DVec3::new(axes[0].y, axes[1].y, axes[2].y).abs()),
            half.dot(DVec3::new(axes[0].z, axes[1].z, axes[2].z).abs()),
        );
        // (Widened once more for the rounding of the turned extents.)
        let reach = reach + DVec3::splat(PLANNED_BOX_PAD_M);
        Self { aabb: Aabb { min: p.centre - reach, max: p.centre + reach }, centre: p.centre, axes, half }
    }

    /// Whether the segment `p0 -> p1` widened by `widen` on every side (its box being `b`) may overlap
    /// the piece: neither the world axes nor the piece's own separate them (the other axes of the full
    /// test are left out, so this errs toward overlapping).
    #[inline(always)]
    fn near(&self, b: &Aabb, p0: DVec3, p1: DVec3, widen: f64) -> bool {
        if !self.aabb.overlaps(b) {
            return false;
        }
        let (a, c) = (p0 - self.centre, p1 - self.centre);
        for i in 0..3 {
            let u = self.axes[i];
            let (x0, x1) = (a.dot(u), c.dot(u));
            let h = self.half[i] + widen;
            if x0.min(x1) > h || x0.max(x1) < -h {
                return false;
            }
        }
        true
    }

    /// [`Piece::near`] for a straight segment, its box widened by nothing.
    #[inline]
    fn near_segment(&self, seg: &Aabb, p0: DVec3, p1: DVec3) -> bool {
        self.near(seg, p0, p1, 0.0)
    }
}

/// A collider of a mover.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedCollider {
    /// Index into [`crate::surfaces::obstacle::ObstacleSet::obstacles`].
    pub obstacle: u32,
    /// Its pieces' places in each interval's list of boxes.
    pub first_piece: u32,
    pub pieces: u32,
}

/// Colliders that move together through intervals of the same length (see the module docs).
#[derive(Clone, Debug)]
pub struct MoverPlan {
    /// Interval `n` holds the steps whose middle lies in `[origin_s + n interval_s, origin_s + (n + 1)
    /// interval_s)`; the first also holds everything before, the last everything after.
    pub origin_s: f64,
    /// Infinite for colliders that stand still (one interval).
    pub interval_s: f64,
    /// `1 / interval_s`.
    per_interval: f64,
    pub intervals: u32,
    pub colliders: Vec<PlannedCollider>,
    /// Boxes per interval (all the colliders' pieces).
    pub pieces: u32,
    /// `intervals * pieces` pieces, interval by interval.
    boxes: Vec<Piece>,
    /// `intervals * pieces` running totals, interval by interval: how far the corners of each piece have
    /// moved, at most, from interval 0 to each (the sum of the largest corner's move between intervals).
    travel: Vec<f64>,
    /// By interval: the running total of the largest of the pieces' moves between intervals.
    travel_any: Vec<f64>,
    /// By interval: the box around its pieces.
    interval_boxes: Vec<Aabb>,
    /// The box around every piece of every interval.
    lifetime_box: Aabb,
    /// The first collider's index over all movers.
    first_collider: u32,
}

const EMPTY: Aabb = Aabb { min: DVec3::INFINITY, max: DVec3::NEG_INFINITY };

fn union(a: Aabb, b: Aabb) -> Aabb {
    Aabb { min: a.min.min(b.min), max: a.max.max(b.max) }
}

impl MoverPlan {
    /// A mover of `colliders` (each with its obstacle and its number of pieces) and the pieces, `intervals`
    /// lists of them in collider order (widened here by [`PLANNED_BOX_PAD_M`]).
    pub fn new(
        origin_s: f64,
        interval_s: f64,
        colliders: &[(u32, u32)],
        pieces: &[PlacedPiece],
    ) -> Result<Self, String> {
        let boxes = pieces;
        let pieces: u32 = colliders.iter().map(|c| c.1).sum();
        if pieces == 0 || boxes.is_empty() || !boxes.len().is_multiple_of(pieces as usize) {
            return Err(format!("{} boxes for {pieces} pieces per interval", boxes.len()));
        }
        if interval_s.is_nan() || interval_s <= 0.0 || !origin_s.is_finite() {
            return Err(format!("interval {interval_s} s from {origin_s} s"));
        }
        let intervals = boxes.len() / pieces as usize;
        let (travel, travel_any) = running_travel(boxes, pieces as usize);
        let boxes: Vec<Piece> = boxes.iter().map(Piece::new).collect();
        let interval_boxes: Vec<Aabb> = boxes
            .chunks(pieces as usize)
            .map(|each| each.iter().map(|p| p.aabb).reduce(union).unwrap_or(EMPTY))
            .collect();
        let mut first_piece = 0;
        let colliders = colliders
            .iter()
            .map(|&(obstacle, pieces)| {
                let c = PlannedCollider { obstacle, first_piece, pieces };
                first_piece += pieces;
                c
            })
            .collect();
        Ok(Self {
            origin_s,
            interval_s,
            per_interval: 1.0 / interval_s,
            intervals: intervals as u32,
            colliders,
            pieces,
            boxes,
            travel,
            travel_any,
            lifetime_box: interval_boxes.iter().copied().reduce(union).unwrap_or(EMPTY),
            interval_boxes,
            first_collider: 0,
        })
    }

    /// The interval of the step whose middle is at `t_mid_s`.
    #[inline]
    pub fn interval_of(&self, t_mid_s: f64) -> u32 {
        Self::interval_at(self.origin_s, self.interval_s, self.intervals, t_mid_s)
    }

    /// The interval of `intervals` from `origin_s`, each `interval_s` long, that holds the step whose
    /// middle is at `t_mid_s` (what a supplier moving its colliders interval by interval must use too).
    #[inline]
    pub fn interval_at(origin_s: f64, interval_s: f64, intervals: u32, t_mid_s: f64) -> u32 {
        clamped_interval((t_mid_s - origin_s) / interval_s, intervals)
    }

    /// [`MoverPlan::interval_of`] by a product instead of a quotient, which may differ by one at an
    /// interval's bound: for the bounds, which look a step beyond the steps they cover.
    #[inline]
    fn interval_near(&self, t_s: f64) -> u32 {
        clamped_interval((t_s - self.origin_s) * self.per_interval, self.intervals)
    }

    /// The pieces in interval `n`.
    #[inline]
    fn boxes(&self, n: u32) -> &[Piece] {
        let p = self.pieces as usize;
        &self.boxes[n as usize * p..(n as usize + 1) * p]
    }

    /// The box around every piece in interval `n`.
    #[inline]
    pub fn interval_box(&self, n: u32) -> Aabb {
        self.interval_boxes[n as usize]
    }

    /// The earliest time in `[from, limit]` at which the flight may be near one of the colliders in a step,
    /// or `None` (see [`PlannedObstacles::clear_until`]): tried against the pieces of the first of
    /// `regions` that holds the flight, or of one made again around it. Looks longer than twice
    /// [`HEAD_STEPS`] try their first steps apart from the rest.
    fn first_near(
        &self,
        arc: &Parabola,
        (from, limit): (f64, f64),
        dt: f64,
        regions: &mut MoverRegions,
        candidates: &mut Vec<u32>,
    ) -> Option<f64> {
        if from.is_nan() || limit.is_nan() || from > limit {
            return None;
        }
        let (b, _) = arc.span(from, limit);
        let region = match regions.holding(&b, from, limit) {
            Some(k) => &regions.slots[k],
            None => {
                let region = regions.replaced();
                self.make_region(region, &b, (from, limit), dt);
                region
            }
        };
        if region.pieces.is_empty() {
            return None;
        }
        candidates.clear();
        candidates.extend_from_slice(&region.pieces);
        let all = 0..candidates.len();
        // The first steps apart: a flight that leaves a carried nozzle is near its head only then, and the
        // rest, starting farther from the head than the head travels over it, is cleared at once.
        let head = from + HEAD_STEPS * dt;
        if limit - head > HEAD_STEPS * dt {
            self.refine(arc, (from, head), dt, all.clone(), candidates)
                .or_else(|| self.refine(arc, (head, limit), dt, all, candidates))
        } else {
            self.refine(arc, (from, limit), dt, all, candidates)
        }
    }

    /// Makes `region` around a flight's box `b` over the times `[from, limit]`, grown by a quarter of the
    /// box's longest side and of the time (the flights looked along next mostly left the same nozzle in the
    /// same step), with every piece that a look within it may find near at its top: the piece's box, over
    /// the steps' intervals, as it stands in each (over one or two), or in the middle one widened by twice
    /// the piece's travel over them all (a look's own middle interval and its travel from there lie within
    /// it).
    fn make_region(&self, region: &mut Region, b: &Aabb, (from, limit): (f64, f64), dt: f64) {
        let grow = REGION_GROWTH * (b.max - b.min).max_element() + REGION_MARGIN_M;
        let later = REGION_GROWTH * (limit - from);
        let (area, from_s, to_s) = (widened(b, grow), from - later, limit + later);
        let (n0, n1) = (self.interval_near(from_s - dt), self.interval_near(to_s + dt));
        region.area = area;
        (region.from_s, region.to_s) = (from_s, to_s);
        region.pieces.clear();
        // (Widened by a flight box's own margin: the parts a look is cut into may round a little past the
        // box of the whole.)
        let area = widened(&area, ARC_PAD_M);
        let p = self.pieces as usize;
        let at = |n: u32, k: usize| n as usize * p + k;
        let middle = n0 + (n1 - n0) / 2;
        // The box around all the pieces first (widened by the most any piece travels).
        let any = if n1 - n0 <= 1 {
            self.interval_box(n0).overlaps(&area) || self.interval_box(n1).overlaps(&area)
        } else {
            let w = self.travel_any[n1 as usize] - self.travel_any[n0 as usize];
            self.interval_box(middle).overlaps(&widened(&area, 2.0 * w))
        };
        if !any {
            return;
        }
        for k in 0..p {
            let near = if n1 - n0 <= 1 {
                self.boxes[at(n0, k)].aabb.overlaps(&area) || self.boxes[at(n1, k)].aabb.overlaps(&area)
            } else {
                let w = self.travel[at(n1, k)] - self.travel[at(n0, k)];
                self.boxes[at(middle, k)].aabb.overlaps(&widened(&area, 2.0 * w))
            };
            if near {
                region.pieces.push(k as u32);
            }
        }
    }

    /// The start of the first part of `[t0, t1]`, down to two steps long, in which the flight may come near
    /// a piece among `candidates[range]` (indices into an interval's pieces) in a step of that time: the
    /// steps that fly then belong to intervals `n0..=n1` (their middles within a step of the time). Over
    /// one or two intervals each piece is tried as it stands in each; over more, the pieces lie within their
    /// travel of the piece in the middle interval. Near: the flight's box (widened by that travel) overlaps
    /// the piece's box, and its chord, widened by the travel and by how far the parabola strays from it,
    /// the piece. The candidates near in `[t0, t1]` are pushed after the others for the halves: a piece the
    /// flight may meet in a step of a half is near in every span holding that step, the whole too.
    fn refine(
        &self,
        arc: &Parabola,
        (t0, t1): (f64, f64),
        dt: f64,
        range: std::ops::Range<usize>,
        candidates: &mut Vec<u32>,
    ) -> Option<f64> {
        let (n0, n1) = (self.interval_near(t0 - dt), self.interval_near(t1 + dt));
        let (b, (p0, p1, sag)) = arc.span(t0, t1);
        let start = candidates.len();
        // The box around all the pieces first.
        let any = if n1 - n0 <= 1 {
            b.overlaps(&self.interval_box(n0)) || b.overlaps(&self.interval_box(n1))
        } else {
            let middle = n0 + (n1 - n0) / 2;
            let d = (self.travel_any[middle as usize] - self.travel_any[n0 as usize])
                .max(self.travel_any[n1 as usize] - self.travel_any[middle as usize]);
            widened(&b, d).overlaps(&self.interval_box(middle))
        };
        if !any {
            return None;
        }
        let p = self.pieces as usize;
        for i in range {
            let k = candidates[i] as usize;
            if near_over(&self.boxes, &self.travel, p, k, (n0, n1), &b, (p0, p1, sag)) {
                candidates.push(k as u32);
            }
        }
        let end = candidates.len();
        let found = if end == start {
            None
        } else if t1 - t0 <= 2.0 * dt || (t1 - t0).is_nan() {
            Some(t0)
        } else {
            let mid = 0.5 * (t0 + t1);
            self.refine(arc, (t0, mid), dt, start..end, candidates)
                .or_else(|| self.refine(arc, (mid, t1), dt, start..end, candidates))
        };
        candidates.truncate(start);
        found
    }
}

/// Whether a flight (its box `b`, its chord `p0 -> p1` and how far it strays from it) may come near box
/// `k` of `stride` per interval (`boxes`, with their running totals of `travel`) in a step of intervals
/// `n0..=n1`: over one or two intervals the box as it stands in each; over more, the box in the middle one
/// widened by how far it travels from there.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn near_over(
    boxes: &[Piece],
    travel: &[f64],
    stride: usize,
    k: usize,
    (n0, n1): (u32, u32),
    b: &Aabb,
    (p0, p1, sag): (DVec3, DVec3, f64),
) -> bool {
    let at = |n: u32| n as usize * stride + k;
    let near_in = |n: u32, d: f64| boxes[at(n)].near(&widened(b, d), p0, p1, sag + d);
    if n1 - n0 <= 1 {
        return near_in(n0, 0.0) || (n1 != n0 && near_in(n1, 0.0));
    }
    let middle = n0 + (n1 - n0) / 2;
    let d = (travel[at(middle)] - travel[at(n0)]).abs().max((travel[at(n1)] - travel[at(middle)]).abs());
    near_in(middle, d)
}

/// The interval `x` intervals from the origin lies in, of `intervals`: NaN and negative to the first (an
/// infinite interval has one). A cast truncates: the floor of a number not below 0, without a call into
/// the maths library.
#[inline]
fn clamped_interval(x: f64, intervals: u32) -> u32 {
    if x >= 0.0 { (x.min(intervals.saturating_sub(1) as f64)) as u32 } else { 0 }
}

/// `b` widened by `d` on every side.
#[inline]
fn widened(b: &Aabb, d: f64) -> Aabb {
    Aabb { min: b.min - DVec3::splat(d), max: b.max + DVec3::splat(d) }
}

/// The running totals of the pieces' travel (see [`MoverPlan::travel`]) for `placed`, lists of `pieces`
/// interval by interval: each piece's largest corner move from one interval to the next (a rigid move of a
/// box takes every point of it no farther than its farthest corner goes), and the largest over the pieces.
fn running_travel(placed: &[PlacedPiece], pieces: usize) -> (Vec<f64>, Vec<f64>) {
    let corners = |p: &PlacedPiece| {
        let (half, centre, rotation) = (p.half.abs() + DVec3::splat(PLANNED_BOX_PAD_M), p.centre, p.rotation);
        (0..8).map(move |c| {
            let sign = DVec3::new(
                if c & 1 == 0 { -1.0 } else { 1.0 },
                if c & 2 == 0 { -1.0 } else { 1.0 },
                if c & 4 == 0 { -1.0 } else { 1.0 },
            );
            centre + rotation * (half * sign)
        })
    };
    let mut travel = vec![0.0; placed.len()];
    let mut travel_any = vec![0.0; placed.len() / pieces];
    for n in 1..placed.len() / pieces {
        let mut most = 0.0f64;
        for k in 0..pieces {
            let (was, now) = (&placed[(n - 1) * pieces + k], &placed[n * pieces + k]);
            let moved = corners(was).zip(corners(now)).map(|(a, b)| a.distance(b)).fold(0.0, f64::max);
            // (A step to spare for the rounding of the sums and of the boxes' corners.)
            let moved = moved * (1.0 + 1e-9) + 1e-9;
            travel[n * pieces + k] = travel[(n - 1) * pieces + k] + moved;
            most = most.max(moved);
        }
        travel_any[n] = travel_any[n - 1] + most;
    }
    (travel, travel_any)
}

/// The parabola `p + v s + g s^2 / 2`, `s` the time since `anchor_s`, with what every part of a look
/// reads of it worked out once: where each coordinate turns (its time and value, `NaN` without gravity
/// along it) and the length of `g`.
#[derive(Clone, Copy, Debug)]
struct Parabola {
    p: DVec3,
    v: DVec3,
    g: DVec3,
    anchor_s: f64,
    apex_s: DVec3,
    apex: DVec3,
    g_length: f64,
}

/// How far a flight's box is widened beyond the parabola's: the chords of the steps are worked out with
/// other roundings.
const ARC_PAD_M: f64 = 1e-6;

impl Parabola {
    fn new(p: DVec3, v: DVec3, g: DVec3, anchor_s: f64) -> Self {
        let (mut apex_s, mut apex) = (DVec3::NAN, DVec3::NAN);
        for k in 0..3 {
            if g[k] != 0.0 {
                apex_s[k] = -v[k] / g[k];
                apex[k] = p[k] + v[k] * apex_s[k] + 0.5 * g[k] * apex_s[k] * apex_s[k];
            }
        }
        Self { p, v, g, anchor_s, apex_s, apex, g_length: g.length() }
    }

    /// Over the times `[t0, t1]`: the box around the parabola, its chord, and how far the parabola (and
    /// every chord between two of its points in that time) strays from the chord at most: `|g| (t1 -
    /// t0)^2 / 8`, with the box's margins.
    #[inline]
    fn span(&self, t0: f64, t1: f64) -> (Aabb, (DVec3, DVec3, f64)) {
        let (s0, s1) = (t0 - self.anchor_s, t1 - self.anchor_s);
        let at = |s: f64| self.p + self.v * s + self.g * (0.5 * s * s);
        let (a, b) = (at(s0), at(s1));
        let (mut lo, mut hi) = (a.min(b), a.max(b));
        for k in 0..3 {
            // (False for a NaN time: no gravity along this axis.)
            if self.apex_s[k] > s0 && self.apex_s[k] < s1 {
                lo[k] = lo[k].min(self.apex[k]);
                hi[k] = hi[k].max(self.apex[k]);
            }
        }
        let pad = DVec3::splat(ARC_PAD_M) + lo.abs().max(hi.abs()) * 1e-12;
        let span = t1 - t0;
        let scale = a.abs().max(b.abs()).max_element();
        let sag = self.g_length * span * span / 8.0 + ARC_PAD_M + scale * 1e-12;
        (Aabb { min: lo - pad, max: hi + pad }, (a, b, sag))
    }
}

/// How many steps at the start of a look are tried apart from the rest ([`MoverPlan::first_near`]).
const HEAD_STEPS: f64 = 4.0;

/// How much a region is grown beyond the flight it is made around, as a share of the box's longest side
/// and of the look's time ([`NearbyPieces`]).
const REGION_GROWTH: f64 = 0.25;

/// And by this much more, in metres.
const REGION_MARGIN_M: f64 = 0.02;

/// The pieces of each mover that may come near a region over a span of time, kept for the looks that
/// follow: the particles forecast one after another mostly left the same nozzle in the same step, and their
/// flights lie close together. A look whose flight box and time lie within the mover's region is tried
/// against those pieces only; otherwise the region is made again around it. A piece left out is one the
/// look would not find near at its top, so what the looks find does not depend on the regions (nor on
/// which flights were looked along before), only how many pieces they try.
#[derive(Clone, Debug, Default)]
pub struct NearbyPieces {
    /// The plan and the step the regions were made for (its address and the step's bits): kept with
    /// another, they are dropped.
    made_for: (usize, u64),
    /// By mover.
    regions: Vec<MoverRegions>,
    /// The candidates of a look, kept to spare an allocation per look.
    candidates: Vec<u32>,
}

impl NearbyPieces {
    /// Keeps regions for `plan`'s looks in steps of `dt_s`, made anew if they were kept for another.
    fn keep_for(&mut self, plan: &PlannedObstacles, dt_s: f64) {
        let made_for = (plan as *const PlannedObstacles as usize, dt_s.to_bits());
        if self.made_for != made_for || self.regions.len() != plan.movers.len() {
            self.made_for = made_for;
            self.regions = vec![MoverRegions::default(); plan.movers.len()];
        }
    }

    /// The pieces of mover `m` that a segment with the box `seg` in the step whose middle is at `t_mid_s`
    /// may come near, if a region kept holds it: a piece left out has no box in the region's time that
    /// overlaps the region.
    #[inline]
    fn pieces_near(&self, plan: &PlannedObstacles, m: usize, seg: &Aabb, t_mid_s: f64) -> Option<&[u32]> {
        if self.made_for.0 != plan as *const PlannedObstacles as usize {
            return None;
        }
        let regions = self.regions.get(m)?;
        regions.holding(seg, t_mid_s, t_mid_s).map(|k| &regions.slots[k].pieces[..])
    }
}

/// How many regions are kept for each mover: flights leaving the nozzle, flights nearing the surfaces and
/// rebounds are looked along in turn.
const REGION_SLOTS: usize = 4;

/// The regions kept for one mover, the oldest replaced first.
#[derive(Clone, Debug, Default)]
struct MoverRegions {
    slots: [Region; REGION_SLOTS],
    next: usize,
}

impl MoverRegions {
    /// The first region that holds the box `b` over `[from, limit]`.
    #[inline]
    fn holding(&self, b: &Aabb, from: f64, limit: f64) -> Option<usize> {
        self.slots.iter().position(|r| r.holds(b, from, limit))
    }

    /// The region to make anew.
    fn replaced(&mut self) -> &mut Region {
        let k = self.next;
        self.next = (k + 1) % REGION_SLOTS;
        &mut self.slots[k]
    }
}

/// A region of space over a span of time, and the pieces of a mover that may come near it in a step then
/// (ascending).
#[derive(Clone, Debug)]
struct Region {
    area: Aabb,
    from_s: f64,
    to_s: f64,
    pieces: Vec<u32>,
}

impl Default for Region {
    fn default() -> Self {
        // Holds nothing: made at the first look.
        Self { area: EMPTY, from_s: f64::INFINITY, to_s: f64::NEG_INFINITY, pieces: Vec::new() }
    }
}

impl Region {
    /// Whether the flight box `b` over `[from, limit]` lies within the region.
    #[inline]
    fn holds(&self, b: &Aabb, from: f64, limit: f64) -> bool {
        from >= self.from_s
            && limit <= self.to_s
            && self.area.min.cmple(b.min).all()
            && b.max.cmple(self.area.max).all()
    }
}

/// Every planned obstacle: the movers and the caster that tests their colliders exactly.
#[derive(Clone)]
pub struct PlannedObstacles {
    pub movers: Vec<MoverPlan>,
    pub caster: Arc<dyn PlannedCaster>,
    /// The obstacles this covers ([`crate::surfaces::obstacle::ObstacleSet::obstacles`]'s length when made).
    pub obstacles: usize,
}

impl std::fmt::Debug for PlannedObstacles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlannedObstacles").field("movers", &self.movers).field("obstacles", &self.obstacles).finish()
    }
}

impl PlannedObstacles {
    pub fn new(mut movers: Vec<MoverPlan>, caster: Arc<dyn PlannedCaster>, obstacles: usize) -> Self {
        let mut first = 0;
        for m in &mut movers {
            m.first_collider = first;
            first += m.colliders.len() as u32;
        }
        Self { movers, caster, obstacles }
    }

    /// The caster for the step whose middle is at `t_mid_s`.
    pub fn at(&self, t_mid_s: f64) -> PlannedStep<'_> {
        PlannedStep { plan: self, t_mid_s, nearby: None }
    }

    /// [`PlannedObstacles::at`], trying only the pieces `nearby` keeps near a region where the region holds
    /// the segment (the others' boxes do not overlap it then): the same hits.
    pub fn at_near<'a>(&'a self, t_mid_s: f64, nearby: &'a NearbyPieces) -> PlannedStep<'a> {
        PlannedStep { plan: self, t_mid_s, nearby: Some(nearby) }
    }

    /// Every piece box over the intervals of the steps whose middles lie in `[from_mid_s, to_mid_s]`, by
    /// obstacle (`obstacles` lists, each a box per piece): what the step-by-step free-flight bound reads
    /// for that time.
    pub fn boxes_during(&self, from_mid_s: f64, to_mid_s: f64) -> Vec<Vec<Aabb>> {
        let mut by_obstacle: Vec<Vec<Aabb>> = vec![Vec::new(); self.obstacles];
        for m in &self.movers {
            let (n0, n1) = (m.interval_of(from_mid_s), m.interval_of(to_mid_s));
            for c in &m.colliders {
                let Some(list) = by_obstacle.get_mut(c.obstacle as usize) else { continue };
                for k in 0..c.pieces as usize {
                    let piece = (n0..=n1).map(|n| m.boxes(n)[c.first_piece as usize + k].aabb).reduce(union);
                    list.extend(piece);
                }
            }
        }
        by_obstacle
    }

    /// A time before which no step that ends earlier can bring the flight `(p, v)` at `anchor_s` (under
    /// gravity `g`) to an obstacle, looking from `from_s` (the start of the first step not yet tested) up
    /// to `limit_s`; `limit_s` itself when nothing is near before it. Steps of `dt_s`. `nearby` keeps the
    /// pieces near the last flights looked along (for this plan's looks only).
    #[allow(clippy::too_many_arguments)]
    pub fn clear_until(
        &self,
        p: DVec3,
        v: DVec3,
        g: DVec3,
        anchor_s: f64,
        from_s: f64,
        limit_s: f64,
        dt_s: f64,
        nearby: &mut NearbyPieces,
    ) -> f64 {
        if !(p.is_finite() && v.is_finite() && from_s.is_finite() && limit_s < f64::INFINITY) {
            return f64::NEG_INFINITY;
        }
        let arc = Parabola::new(p, v, g, anchor_s);
        let mut soonest = limit_s;
        nearby.keep_for(self, dt_s);
        let NearbyPieces { regions, candidates, .. } = nearby;
        for (m, regions) in self.movers.iter().zip(regions) {
            if let Some(t) = m.first_near(&arc, (from_s, soonest), dt_s, regions, candidates) {
                // The step that reaches `t` ends at or after it: a step to spare for rounding.
                soonest = soonest.min(t - dt_s);
            }
        }
        soonest
    }

    /// A box around every piece of every interval, by mover.
    pub fn lifetime_boxes(&self) -> impl Iterator<Item = Aabb> + '_ {
        self.movers.iter().map(|m| m.lifetime_box)
    }
}

/// The planned obstacles at their poses for one step.
#[derive(Clone, Copy)]
pub struct PlannedStep<'a> {
    plan: &'a PlannedObstacles,
    t_mid_s: f64,
    /// The pieces kept near the flights looked along, tried instead of every piece where they hold.
    nearby: Option<&'a NearbyPieces>,
}

impl PlannedStep<'_> {
    /// Whether the segment `p0 -> p1` (its box `seg`) comes near a piece of a collider at its pose for the
    /// step.
    #[inline]
    pub fn near(&self, seg: &Aabb, p0: DVec3, p1: DVec3) -> bool {
        self.plan.movers.iter().enumerate().any(|(j, m)| {
            let n = m.interval_of(self.t_mid_s);
            if !m.interval_box(n).overlaps(seg) {
                return false;
            }
            let boxes = m.boxes(n);
            match self.nearby.and_then(|nearby| nearby.pieces_near(self.plan, j, seg, self.t_mid_s)) {
                Some(listed) => listed.iter().any(|&k| boxes[k as usize].near_segment(seg, p0, p1)),
                None => boxes.iter().any(|b| b.near_segment(seg, p0, p1)),
            }
        })
    }
}

impl ObstacleCaster for PlannedStep<'_> {
    fn first_hit(&self, p0: DVec3, p1: DVec3) -> Option<ObstacleHit> {
        let seg = Aabb::of_segment(p0, p1);
        let mut best: Option<ObstacleHit> = None;
        for (j, m) in self.plan.movers.iter().enumerate() {
            let n = m.interval_of(self.t_mid_s);
            if !m.interval_box(n).overlaps(&seg) {
                continue;
            }
            let boxes = m.boxes(n);
            let listed = self.nearby.and_then(|nearby| nearby.pieces_near(self.plan, j, &seg, self.t_mid_s));
            // Through the listed pieces (ascending) collider by collider.
            let mut next = 0;
            for (c, collider) in m.colliders.iter().enumerate() {
                let (first, end) = (collider.first_piece as usize, (collider.first_piece + collider.pieces) as usize);
                let near = match listed {
                    Some(listed) => {
                        let from = next;
                        while next < listed.len() && (listed[next] as usize) < end {
                            next += 1;
                        }
                        listed[from..next].iter().any(|&k| boxes[k as usize].near_segment(&seg, p0, p1))
                    }
                    None => boxes[first..end].iter().any(|b| b.near_segment(&seg, p0, p1)),
                };
                if !near {
                    continue;
                }
                let Some((t, normal)) = self.plan.caster.cast(m.first_collider + c as u32, n, p0, p1) else {
                    continue;
                };
                // The earliest; ties to the first collider.
                if best.is_none_or(|b| t < b.t) {
                    best = Some(ObstacleHit { t, point: p0 + (p1 - p0) * t, normal, obstacle: collider.obstacle });
                }
            }
        }
        best
    }

    #[inline]
    fn may_hit(&self, _index: &SurfaceIndex, p0: DVec3, p1: DVec3) -> bool {
        self.near(&Aabb::of_segment(p0, p1), p0, p1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Never;
    impl PlannedCaster for Never {
        fn cast(&self, _: u32, _: u32, _: DVec3, _: DVec3) -> Option<(f64, DVec3)> {
            None
        }
    }

    /// A unit cube that moves 1 m along +x per interval of 0.1 s, for 10 intervals.
    fn moving_cube() -> PlannedObstacles {
        let pieces: Vec<PlacedPiece> = (0..10)
            .map(|n| PlacedPiece {
                centre: DVec3::new(n as f64 + 0.5, 0.5, 0.5),
                rotation: bevy::math::DQuat::IDENTITY,
                half: DVec3::splat(0.5),
            })
            .collect();
        let mover = MoverPlan::new(0.0, 0.1, &[(0, 1)], &pieces).unwrap();
        PlannedObstacles::new(vec![mover], Arc::new(Never), 1)
    }

    #[test]
    fn steps_belong_to_the_interval_of_their_middle() {
        let plan = moving_cube();
        let m = &plan.movers[0];
        for (t, n) in [(-5.0, 0), (0.05, 0), (0.0999, 0), (0.1001, 1), (0.95, 9), (50.0, 9), (f64::NAN, 0)] {
            assert_eq!(m.interval_of(t), n, "t = {t}");
        }
    }

    #[test]
    fn the_bound_finds_where_a_flight_meets_the_moving_box_and_no_earlier() {
        let plan = moving_cube();
        let dt = 0.001;
        // At rest at x = 5.5 inside the cube's path: the cube is there in interval 5, from 0.5 s.
        let g = DVec3::ZERO;
        let (p, v) = (DVec3::new(5.5, 0.5, 0.5), DVec3::ZERO);
        let t = plan.clear_until(p, v, g, 0.0, 0.0, 2.0, dt, &mut NearbyPieces::default());
        assert!(t <= 0.5 - dt && t > 0.5 - 5.0 * dt, "wakes just before 0.5 s, not at {t}");
        // Above the cube's path: never near before the limit.
        let t = plan.clear_until(DVec3::new(5.5, 1.5, 0.5), v, g, 0.0, 0.0, 2.0, dt, &mut NearbyPieces::default());
        assert_eq!(t, 2.0);
        // Falling onto the path from 1.2 m above it after it has passed: x = 0.5 is held by interval 0,
        // and the particle reaches y = 1 (inside the pad) at about 0.2 s, when the cube is at x = 2.
        let fall = |x: f64| {
            let g = DVec3::new(0.0, -9.81, 0.0);
            plan.clear_until(DVec3::new(x, 1.2, 0.5), v, g, 0.0, 0.0, 2.0, dt, &mut NearbyPieces::default())
        };
        let t = fall(0.5);
        assert_eq!(t, 2.0, "the cube has moved on: {t}");
        // The same fall in x = 2.5, where the cube is from 0.2 s to 0.3 s.
        let t = fall(2.5);
        assert!(t > 0.15 && t < 0.21, "{t}");
    }

    #[test]
    fn a_turned_piece_is_tested_by_its_own_axes_too() {
        // A 2 m x 0.2 m x 0.2 m bar turned 45 degrees about z: its box is 1.56 m square in x and y.
        let piece = Piece::new(&PlacedPiece {
            centre: DVec3::ZERO,
            rotation: bevy::math::DQuat::from_rotation_z(std::f64::consts::FRAC_PI_4),
            half: DVec3::new(1.0, 0.1, 0.1),
        });
        // Short segments along x at (x, y).
        let near = |x: f64, y: f64| {
            let (p0, p1) = (DVec3::new(x - 0.01, y, 0.0), DVec3::new(x + 0.01, y, 0.0));
            piece.near_segment(&Aabb::of_segment(p0, p1), p0, p1)
        };
        let p = DVec3::new(0.6, -0.6, 0.0);
        assert!(piece.aabb.overlaps(&Aabb::of_segment(p, p)), "in the box around the bar");
        assert!(!near(0.6, -0.6), "but off the bar");
        assert!(near(0.6, 0.6), "on the bar");
        assert!(near(0.0, 0.0));
        // A long segment past the bar's end, along it: apart on the bar's own axis.
        let (p0, p1) = (DVec3::new(0.75, 0.75, 0.0), DVec3::new(3.0, 3.0, 0.0));
        assert!(piece.aabb.overlaps(&Aabb::of_segment(p0, p1)));
        assert!(!piece.near_segment(&Aabb::of_segment(p0, p1), p0, p1));
    }

    /// Reports a hit at every cast, the sooner the later the collider: which one a step's test returns
    /// tells which colliders it cast.
    struct Touch;
    impl PlannedCaster for Touch {
        fn cast(&self, collider: u32, _: u32, _: DVec3, p1: DVec3) -> Option<(f64, DVec3)> {
            Some((0.5 - 0.1 * collider as f64, -p1.normalize_or_zero()))
        }
    }

    /// A bar of two colliders, three pieces each, swinging about the y axis 0.05 rad per interval of 5 ms.
    fn swinging_bar() -> PlannedObstacles {
        let mut pieces = Vec::new();
        for n in 0..40 {
            let turn = bevy::math::DQuat::from_rotation_y(0.05 * n as f64);
            for k in 0..6 {
                let centre = turn * DVec3::new(0.25 + 0.5 * k as f64, 1.0, 0.0);
                pieces.push(PlacedPiece { centre, rotation: turn, half: DVec3::new(0.25, 0.1, 0.1) });
            }
        }
        let mover = MoverPlan::new(0.0, 0.005, &[(0, 3), (1, 3)], &pieces).unwrap();
        PlannedObstacles::new(vec![mover], Arc::new(Touch), 2)
    }

    #[test]
    fn the_pieces_kept_near_earlier_flights_change_no_look_and_no_hit() {
        use rand::{Rng, SeedableRng};
        let plan = swinging_bar();
        let (g, dt) = (DVec3::new(0.0, -9.81, 0.0), 0.001);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut kept = NearbyPieces::default();
        let (mut near, mut hits) = (0, 0);
        for flight in 0..400 {
            // Bursts of alike flights (as a nozzle's): falling onto the bar where it is then, leaving its
            // outer end outward, or far from it.
            let burst = flight / 20;
            let from = 0.008 * burst as f64 + rng.random_range(0.0..0.001);
            let turn = bevy::math::DQuat::from_rotation_y(10.0 * from);
            let jitter =
                DVec3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1));
            let speed = rng.random_range(5.0..30.0);
            let (p, v) = match burst % 3 {
                0 => (turn * DVec3::new(0.5 + 0.1 * burst as f64, 1.4, 0.0) + jitter, (jitter - DVec3::Y) * speed),
                1 => (turn * DVec3::new(3.05, 1.0, 0.0) + jitter, (turn * DVec3::X + jitter) * speed),
                _ => (DVec3::new(0.0, 1.0, 4.0) + jitter, (DVec3::Z + jitter) * speed),
            };
            let limit = from + rng.random_range(0.005..0.12);
            let shared = plan.clear_until(p, v, g, from, from, limit, dt, &mut kept);
            let alone = plan.clear_until(p, v, g, from, from, limit, dt, &mut NearbyPieces::default());
            assert_eq!(shared.to_bits(), alone.to_bits(), "flight {flight}: {shared} against {alone}");
            near += usize::from(shared < limit);
            // Its steps tested against the pieces kept, and against every piece.
            for k in 0..((limit - from) / dt) as usize {
                let (t0, t1) = (from + k as f64 * dt, from + (k + 1) as f64 * dt);
                let at = |t: f64| p + v * (t - from) + 0.5 * g * (t - from) * (t - from);
                let (p0, p1) = (at(t0), at(t1));
                let listed = plan.at_near(0.5 * (t0 + t1), &kept).first_hit(p0, p1);
                let every = plan.at(0.5 * (t0 + t1)).first_hit(p0, p1);
                assert_eq!(listed, every, "flight {flight}, step {k}");
                hits += usize::from(every.is_some());
            }
        }
        // Both cases are met: flights near the bar and clear of it, steps that strike it.
        assert!(near > 40 && near < 360, "{near} of 400 flights near");
        assert!(hits > 20, "{hits} steps strike");
    }

    #[test]
    fn the_reach_boxes_cover_the_intervals_of_their_time() {
        let plan = moving_cube();
        let b = plan.boxes_during(0.25, 0.45);
        assert_eq!(b.len(), 1);
        assert_eq!(b[0].len(), 1);
        // Widened twice: the piece, and its box.
        let pad = 2.0 * PLANNED_BOX_PAD_M;
        let (min, max) = (DVec3::new(2.0 - pad, -pad, -pad), DVec3::new(5.0 + pad, 1.0 + pad, 1.0 + pad));
        assert!((b[0][0].min - min).abs().max_element() < 1e-12, "{:?}", b[0][0]);
        assert!((b[0][0].max - max).abs().max_element() < 1e-12, "{:?}", b[0][0]);
    }
}
