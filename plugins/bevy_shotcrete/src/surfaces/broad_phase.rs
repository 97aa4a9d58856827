//! A bounding-volume hierarchy over the cylinder surfaces (bars, pipes, linings), so that a rebar mesh of
//! hundreds of bars costs a particle a few box tests rather than one test per bar.
//!
//! Two queries: which cylinders' boxes a segment's box overlaps (for the exact test), and a lower bound on
//! the time before a particle can strike any cylinder (for the free-flight bound that lets a particle skip
//! collision tests, [`crate::surfaces::surface::SurfaceIndex::time_to_reach`]). The time bound works per axis: to
//! enter a box a particle must close its gap on every axis it lies outside of, each at the speed and
//! acceleration of that axis alone ([`FreeFlight::box_time`]), so a particle crossing the plane of a mesh
//! between its bars, or falling parallel to them, gets a long bound although a bar is near. Where the flight
//! is known to be the exact parabola (the analytic integrator without drag) the time a particle enters a
//! box is solved exactly instead ([`FreeFlight::parabola_entry`]): a particle threading a mesh then enters
//! no bar's box at all, and sleeps from the nozzle to the wall behind it.

use bevy::math::DVec3;

use crate::physics::geometry::Aabb;

/// One cylinder as the tree sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CylinderEntry {
    /// Index of the surface in [`crate::surfaces::surface::SurfaceIndex::surfaces`].
    pub surface: u32,
    pub aabb: Aabb,
    pub origin: DVec3,
    /// Unit axis.
    pub axis: DVec3,
    pub radius: f64,
    pub half_length: f64,
    /// The whole inside counts as the cylinder (an encased bar at its largest coat, whose surface may lie
    /// anywhere within), not only its wall (a tunnel is entered from inside).
    pub solid: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Node {
    Leaf { aabb: Aabb, start: u32, count: u32 },
    Inner { aabb: Aabb, left: u32, right: u32 },
}

impl Node {
    fn aabb(&self) -> &Aabb {
        match self {
            Node::Leaf { aabb, .. } | Node::Inner { aabb, .. } => aabb,
        }
    }
}

/// The hierarchy.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CylinderTree {
    entries: Vec<CylinderEntry>,
    nodes: Vec<Node>,
}

const LEAF_SIZE: usize = 2;

/// The box around `boxes` (an empty box, inside out, for none).
pub(crate) fn union(boxes: impl Iterator<Item = Aabb>) -> Aabb {
    boxes.fold(Aabb { min: DVec3::INFINITY, max: DVec3::NEG_INFINITY }, |a, b| Aabb {
        min: a.min.min(b.min),
        max: a.max.max(b.max),
    })
}

impl CylinderTree {
    /// Builds the tree top down, splitting each set of cylinders where the surface-area heuristic says a
    /// random segment is least likely to have to visit both halves: over every axis and every cut of the
    /// cylinders sorted by centre along it, the least `area(left box) * n_left + area(right box) * n_right`.
    /// (A median split along the longest axis mixed the two directions of a mesh in every box near the
    /// top, so that every box spanned the whole mesh.)
    pub fn new(mut entries: Vec<CylinderEntry>) -> Self {
        let mut nodes = Vec::new();
        if !entries.is_empty() {
            let n = entries.len();
            Self::build(&mut entries, 0, n, &mut nodes);
        }
        Self { entries, nodes }
    }

    fn build(entries: &mut [CylinderEntry], start: usize, end: usize, nodes: &mut Vec<Node>) -> u32 {
        let aabb = union(entries[start..end].iter().map(|e| e.aabb));
        let id = nodes.len() as u32;
        let n = end - start;
        if n <= LEAF_SIZE {
            nodes.push(Node::Leaf { aabb, start: start as u32, count: n as u32 });
            return id;
        }
        let centre = |e: &CylinderEntry| (e.aabb.min + e.aabb.max) * 0.5;
        // Sort by centre, ties by surface index: the tree depends only on the surfaces.
        let sort = |set: &mut [CylinderEntry], axis: usize| {
            set.sort_by(|a, b| centre(a)[axis].total_cmp(&centre(b)[axis]).then(a.surface.cmp(&b.surface)))
        };
        let area = |b: &Aabb| {
            let d = (b.max - b.min).max(DVec3::ZERO);
            d.x * d.y + d.y * d.z + d.z * d.x
        };
        let mut best = (f64::INFINITY, 0, n / 2);
        for axis in 0..3 {
            let set = &mut entries[start..end];
            sort(set, axis);
            let mut suffix = vec![set[n - 1].aabb; n];
            for k in (0..n - 1).rev() {
                suffix[k] = union([suffix[k + 1], set[k].aabb].into_iter());
            }
            let mut prefix = set[0].aabb;
            for cut in 1..n {
                let cost = area(&prefix) * cut as f64 + area(&suffix[cut]) * (n - cut) as f64;
                if cost < best.0 {
                    best = (cost, axis, cut);
                }
                prefix = union([prefix, set[cut].aabb].into_iter());
            }
        }
        let (_, axis, cut) = best;
        sort(&mut entries[start..end], axis);
        let mid = start + cut;
        nodes.push(Node::Inner { aabb, left: 0, right: 0 });
        let left = Self::build(entries, start, mid, nodes);
        let right = Self::build(entries, mid, end, nodes);
        nodes[id as usize] = Node::Inner { aabb, left, right };
        id
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The box around every cylinder.
    pub fn bounds(&self) -> Option<Aabb> {
        self.nodes.first().map(|n| *n.aabb())
    }

    /// Calls `f` with every cylinder whose box overlaps `seg`.
    #[inline]
    pub fn for_each_overlap(&self, seg: &Aabb, mut f: impl FnMut(&CylinderEntry)) {
        // Most segments miss the root's box: that is settled before the walk's stack is set up.
        if self.nodes.first().is_none_or(|root| !root.aabb().overlaps(seg)) {
            return;
        }
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if !node.aabb().overlaps(seg) {
                continue;
            }
            match *node {
                Node::Leaf { start, count, .. } => {
                    for e in &self.entries[start as usize..(start + count) as usize] {
                        if e.aabb.overlaps(seg) {
                            f(e);
                        }
                    }
                }
                Node::Inner { left, right, .. } => {
                    stack[top] = left;
                    stack[top + 1] = right;
                    top += 2;
                }
            }
        }
    }

    /// Whether `seg` overlaps any cylinder's box.
    pub fn any_overlap(&self, seg: &Aabb) -> bool {
        let mut found = false;
        self.for_each_overlap(seg, |_| found = true);
        found
    }

    /// A lower bound on the time before a particle in `motion` can strike any cylinder, or `best` if that
    /// is smaller (the search prunes every branch that cannot go below it, and stops once the bound is at
    /// most `enough`). Each cylinder's bound is the larger of two: the time to enter its box
    /// ([`FreeFlight::entry_within`]) and the time to cover the distance to its infinite wall at the full
    /// speed bound (less one step `dt` from outside, where a chord between two points outside can cut it;
    /// none from inside, the solid cylinder being convex). A node's box bounds every cylinder below it; a
    /// node whose bound is within a step (per-axis bounds: or an eighth) of the best found is not opened
    /// (the result may be that much lower than the exact minimum, never higher).
    pub fn time_to_enter(&self, motion: &FreeFlight, dt: f64, mut best: f64, enough: f64) -> f64 {
        if self.nodes.is_empty() {
            return best;
        }
        // Per-axis bounds are loose, so a node within an eighth of the best is not worth opening; exact
        // entries are opened unless within a step (a mesh a few centimetres before a wall is one or two
        // steps before it, and waking there costs a test).
        let slack = if motion.chord_margin.is_some() { 0.0 } else { 0.125 };
        // `|v|` and `|g|`, for the distance bounds to the bars' walls.
        let (speed, accel) = (motion.v.length(), motion.g.length());
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            // Nothing below can be entered before the best bound found: nothing to learn here.
            let entry = motion.entry_within(node.aabb(), best);
            if entry == f64::INFINITY {
                continue;
            }
            // Close enough: looking deeper could raise the bound by less than a step (or the slack), not
            // worth the visit; the node's own bound stands for everything below it.
            let close = if best.is_finite() { best - dt.max(slack * best) } else { f64::INFINITY };
            if close <= 0.0 || entry > close {
                best = best.min(entry);
                if best <= enough {
                    return best;
                }
                continue;
            }
            match *node {
                Node::Leaf { start, count, .. } => {
                    for e in &self.entries[start as usize..(start + count) as usize] {
                        let t_box = motion.entry_within(&e.aabb, best);
                        if t_box == f64::INFINITY {
                            continue;
                        }
                        let r = motion.p - e.origin;
                        let a = r.dot(e.axis);
                        let w = (r - e.axis * a).length();
                        let t_wall = if w < e.radius && a.abs() < e.half_length {
                            if e.solid { 0.0 } else { reach(e.radius - w, speed, accel) }
                        } else {
                            // (A solid cylinder's surface may lie anywhere inside it: past its end, only
                            // the distance outside its radius counts.)
                            let off_wall = if e.solid { (w - e.radius).max(0.0) } else { (w - e.radius).abs() };
                            let gap = e.aabb.gap(motion.p).length();
                            reach(gap.max(off_wall), speed, accel) - dt
                        };
                        best = best.min(t_box.max(t_wall));
                    }
                    if best <= enough {
                        return best;
                    }
                }
                Node::Inner { left, right, .. } => {
                    // The nearer child on top of the stack: visited first, it lowers `best` sooner.
                    let gap = |id: u32| self.nodes[id as usize].aabb().gap(motion.p).length_squared();
                    let (near, far) = if gap(left) <= gap(right) { (left, right) } else { (right, left) };
                    stack[top] = far;
                    stack[top + 1] = near;
                    top += 2;
                }
            }
        }
        best
    }
}

/// `a.min(b)` for an `a` that is not NaN: `b` where it is smaller, else `a` (`b` NaN included, as
/// `f64::min` has it). One instruction, where `f64::min` takes five to hand back whichever operand is
/// not NaN; for the free-flight bounds' running minima, none of which is ever NaN.
#[inline(always)]
pub(crate) fn lesser(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// `a.max(b)` for an `a` that is not NaN, as [`lesser`] is `min`.
#[inline(always)]
pub(crate) fn greater(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

/// Smallest `t >= 0` with `a t^2 / 2 + b t >= d` (`a >= 0`; `b` may be negative): how soon a gap `d` can
/// close at initial closing speed `b` and closing acceleration at most `a`. Infinite when it never can.
#[inline]
pub fn reach(d: f64, b: f64, a: f64) -> f64 {
    if d <= 0.0 {
        0.0
    } else if a > 0.0 {
        // The stable root of the quadratic (b + sqrt(..) > 0 even for negative b).
        2.0 * d / (b + (b * b + 2.0 * a * d).sqrt())
    } else if b > 0.0 {
        d / b
    } else {
        f64::INFINITY
    }
}

/// What a free-flight bound may assume of a particle's flight, from weakest to strongest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FlightAssumption {
    /// Drag acts: each velocity component changes by at most the matching component of `|g|` per second,
    /// and drag may slow it, so only a component's closing part counts.
    Dragged,
    /// No drag: the velocity is exactly `v + g t` (explicit Euler keeps this step by step), so a component
    /// moving away counts as negative closing speed (gravity must first turn it round).
    DragFree,
    /// The analytic integrator without drag: the position is exactly the parabola `p + v t + g t^2 / 2`,
    /// and the chord of a step of `dt_s` lies within `|g| dt^2 / 8` of it (along `g`), so the time a
    /// particle enters a box is known exactly ([`FreeFlight::parabola_entry`]).
    Parabola { dt_s: f64 },
}

/// What free-flight bounds know of a particle: where it is, how fast it goes, and how its velocity may
/// change ([`FlightAssumption`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreeFlight {
    pub p: DVec3,
    pub v: DVec3,
    pub g: DVec3,
    /// Per-axis magnitude of gravity.
    pub g_abs: DVec3,
    /// No drag: the velocity is exactly `v + g t`, so a component moving away counts as negative closing
    /// speed.
    pub drag_free: bool,
    /// With [`FlightAssumption::Parabola`]: how far a chord may stray from the parabola on each axis (the sag
    /// `|g_a| dt^2 / 8` and a margin for rounding), by which boxes are widened before the exact entry.
    pub chord_margin: Option<DVec3>,
    /// The one axis gravity acts along (if it acts along one), for the exact entry.
    pub gravity_axis: Option<usize>,
    /// The step, with [`FlightAssumption::Parabola`] (zero otherwise).
    pub dt_s: f64,
    /// With [`FlightAssumption::Parabola`]: the chord's whole sag `|g| dt^2 / 8` and the rounding margin, for
    /// boxes not aligned with the world axes.
    pub chord_sag_m: f64,
}

/// Widening of boxes for the exact entry beyond the chord sag: covers the rounding of positions and roots
/// (about 1e-13 m at 2 km from the origin) many times over.
const ENTRY_MARGIN_M: f64 = 1e-7;

impl FreeFlight {
    pub fn new(p: DVec3, v: DVec3, g: DVec3, foresight: FlightAssumption) -> Self {
        let g_abs = g.abs();
        let (chord_margin, dt_s) = match foresight {
            FlightAssumption::Parabola { dt_s } => {
                (Some(g_abs * (dt_s * dt_s / 8.0) + DVec3::splat(ENTRY_MARGIN_M)), dt_s)
            }
            _ => (None, 0.0),
        };
        let drag_free = foresight != FlightAssumption::Dragged;
        let chord_sag_m = if chord_margin.is_some() { g.length() * dt_s * dt_s / 8.0 + ENTRY_MARGIN_M } else { 0.0 };
        let gravity_axis = match (g.x != 0.0, g.y != 0.0, g.z != 0.0) {
            (true, false, false) => Some(0),
            (false, true, false) => Some(1),
            (false, false, true) => Some(2),
            _ => None,
        };
        Self { p, v, g, g_abs, drag_free, chord_margin, gravity_axis, dt_s, chord_sag_m }
    }

    /// The same gravity terms for another state (nothing recomputed).
    #[inline(always)]
    pub fn from(&self, p: DVec3, v: DVec3) -> Self {
        Self { p, v, ..*self }
    }

    /// How soon a gap `d` closes at closing velocity `toward` with acceleration at most `a`.
    #[inline]
    pub fn gap_time(&self, d: f64, toward: f64, a: f64) -> f64 {
        reach(d, if self.drag_free { toward } else { toward.max(0.0) }, a)
    }

    /// Whether a gap `d` can close within time `t` (`gap_time(d, toward, a) <= t`), without a square root.
    #[inline(always)]
    pub fn can_close_within(&self, d: f64, toward: f64, a: f64, t: f64) -> bool {
        let b = if self.drag_free { toward } else { toward.max(0.0) };
        if d <= 0.0 {
            true
        } else if t == f64::INFINITY {
            // Given long enough, any closing speed or acceleration closes it (and 0 * inf is no answer).
            a > 0.0 || b > 0.0
        } else {
            d <= t * (b + 0.5 * a * t)
        }
    }

    /// `min(t, gap_time(d, toward, a))`, the time worked out only when it is the smaller.
    #[inline]
    pub fn gap_time_below(&self, d: f64, toward: f64, a: f64, t: f64) -> f64 {
        if self.can_close_within(d, toward, a, t) { lesser(t, self.gap_time(d, toward, a)) } else { t }
    }

    /// Whether the particle may be inside `b` within time `t` (`box_time(b) <= t`).
    #[inline(always)]
    pub fn reaches_within(&self, b: &Aabb, t: f64) -> bool {
        self.axis_reaches_within(b, t, 0) && self.axis_reaches_within(b, t, 1) && self.axis_reaches_within(b, t, 2)
    }

    #[inline(always)]
    fn axis_reaches_within(&self, b: &Aabb, t: f64, a: usize) -> bool {
        let (x, v) = (self.p[a], self.v[a]);
        if x < b.min[a] {
            self.can_close_within(b.min[a] - x, v, self.g_abs[a], t)
        } else if x > b.max[a] {
            self.can_close_within(x - b.max[a], -v, self.g_abs[a], t)
        } else {
            true
        }
    }

    /// A lower bound on the time before the particle can be inside `b` (before any chord of its flight
    /// can have a box that overlaps `b`): on each axis the particle lies outside of, the gap must close,
    /// and all of them must, so the bound is the largest per-axis time. Zero inside the box.
    #[inline]
    pub fn box_time(&self, b: &Aabb) -> f64 {
        let mut t: f64 = 0.0;
        for a in 0..3 {
            let (x, v) = (self.p[a], self.v[a]);
            let axis = if x < b.min[a] {
                self.gap_time(b.min[a] - x, v, self.g_abs[a])
            } else if x > b.max[a] {
                self.gap_time(x - b.max[a], -v, self.g_abs[a])
            } else {
                0.0
            };
            t = t.max(axis);
        }
        t
    }

    /// A lower bound on the time before the particle can be inside `b` if that is at most `t`, else
    /// infinity: the exact entry with [`FlightAssumption::Parabola`], the per-axis bound otherwise.
    #[inline(always)]
    pub fn entry_within(&self, b: &Aabb, t: f64) -> f64 {
        let entry = match self.chord_margin {
            // The per-axis answer first (no division, no root): it never says no where the exact one
            // would say yes.
            Some(margin) if self.reaches_within(&Aabb { min: b.min - margin, max: b.max + margin }, t) => {
                self.parabola_entry(b, margin)
            }
            None => return self.box_time_within(b, t),
            _ => f64::INFINITY,
        };
        if entry <= t { entry } else { f64::INFINITY }
    }

    /// The per-axis bound ([`FreeFlight::box_time`]) if it is at most `t`, else infinity.
    #[inline(always)]
    pub fn box_time_within(&self, b: &Aabb, t: f64) -> f64 {
        if self.reaches_within(b, t) { self.box_time(b).min(t) } else { f64::INFINITY }
    }

    /// A lower bound, at most one step `dt_s` early, on the first time `t >= 0` at which the parabola
    /// `p + v t + g t^2 / 2` is inside `b` widened by `margin` on each axis; infinity if it never is.
    ///
    /// On an axis without gravity the particle is inside over one window of time, and all of them over
    /// their intersection. With gravity along one axis (the usual case), its height over that window
    /// ranges between the window's ends and the apex: outside the slab there, never; inside it at the
    /// window's start, or the window no longer than a step, the window's start (no root needed); otherwise
    /// the exact time it next enters the slab. With gravity off the axes, every accelerated axis is solved
    /// exactly: a candidate time moves forward to where each axis is next inside until none moves it, and
    /// is a lower bound whenever that stops. Rounding in the roots is far below the margin.
    pub fn parabola_entry(&self, b: &Aabb, margin: DVec3) -> f64 {
        let lo = b.min - margin - self.p;
        let hi = b.max + margin - self.p;
        if !(lo.element_sum() + hi.element_sum()).is_finite() {
            // Nothing to solve (an unbounded box): zero is always a lower bound.
            return 0.0;
        }
        if lo.cmple(DVec3::ZERO).all() && hi.cmpge(DVec3::ZERO).all() {
            return 0.0;
        }
        let (mut t, mut t_max) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            if self.g[a] != 0.0 {
                continue;
            }
            if self.v[a] == 0.0 {
                if lo[a] > 0.0 || hi[a] < 0.0 {
                    return f64::INFINITY;
                }
                continue;
            }
            let (t0, t1) = (lo[a] / self.v[a], hi[a] / self.v[a]);
            t = t.max(t0.min(t1));
            t_max = t_max.min(t0.max(t1));
        }
        if t > t_max {
            return f64::INFINITY;
        }
        if let Some(a) = self.gravity_axis {
            let (lo, hi, v, g) = (lo[a], hi[a], self.v[a], self.g[a]);
            if t_max.is_finite() {
                let height = |s: f64| s * (v + 0.5 * g * s);
                let (y0, y1) = (height(t), height(t_max));
                let (mut low, mut high) = (y0.min(y1), y0.max(y1));
                let apex = -v / g;
                if apex > t && apex < t_max {
                    low = low.min(height(apex));
                    high = high.max(height(apex));
                }
                if high < lo || low > hi {
                    return f64::INFINITY;
                }
                if (y0 >= lo && y0 <= hi) || t_max - t <= self.dt_s {
                    return t;
                }
            }
            let next = next_inside(lo, hi, v, g, t);
            return if next > t_max { f64::INFINITY } else { next };
        }
        for _ in 0..4 {
            let mut moved = false;
            for a in 0..3 {
                if self.g[a] == 0.0 {
                    continue;
                }
                let next = next_inside(lo[a], hi[a], self.v[a], self.g[a], t);
                if next > t {
                    t = next;
                    moved = true;
                }
            }
            if t > t_max {
                return f64::INFINITY;
            }
            if !moved {
                break;
            }
        }
        t
    }
}

/// The earliest `s >= t` at which `x(s) = v s + g s^2 / 2` (`g != 0`) lies in `[lo, hi]`, or infinity.
#[inline]
pub(crate) fn next_inside(lo: f64, hi: f64, v: f64, g: f64, t: f64) -> f64 {
    first_window(lo, hi, v, g, t).map_or(f64::INFINITY, |w| w.0)
}

/// The first interval of `{s >= t : lo <= x(s) <= hi}` for `x(s) = v s + g s^2 / 2` (`g != 0`): at most
/// two in all (up through the slab, over the top, back down through it).
#[inline]
pub(crate) fn first_window(lo: f64, hi: f64, v: f64, g: f64, t: f64) -> Option<(f64, f64)> {
    // Mirror so that gravity pulls toward negative x: x(s) = v s - k s^2 / 2 with k > 0, a cap.
    let (lo, hi, v, k) = if g < 0.0 { (lo, hi, v, -g) } else { (-hi, -lo, -v, g) };
    let top = v * v / (2.0 * k);
    if top < lo {
        return None;
    }
    // Times at which the cap is at height c (c <= top): roots of k s^2 / 2 - v s + c = 0.
    let roots = |c: f64| {
        let root = (v * v - 2.0 * k * c).max(0.0).sqrt();
        let q = if v > 0.0 { v + root } else { v - root };
        if q == 0.0 {
            (0.0, 0.0)
        } else {
            let (a, b) = (q / k, 2.0 * c / q);
            (a.min(b), a.max(b))
        }
    };
    let (r1, r2) = roots(lo);
    if top > hi {
        // Above the slab between h1 and h2: inside over [r1, h1] and [h2, r2].
        let (h1, h2) = roots(hi);
        if t <= h1 {
            Some((t.max(r1), h1))
        } else if t <= r2 {
            Some((t.max(h2), r2))
        } else {
            None
        }
    } else if t <= r2 {
        Some((t.max(r1), r2))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bar(k: u32, x: f64) -> CylinderEntry {
        let (r, h) = (0.01, 1.0);
        CylinderEntry {
            surface: k,
            aabb: Aabb { min: DVec3::new(x - r, -h, -r), max: DVec3::new(x + r, h, r) },
            origin: DVec3::new(x, 0.0, 0.0),
            axis: DVec3::Y,
            radius: r,
            half_length: h,
            solid: false,
        }
    }

    /// The tree's bound with every cylinder looked at: one leaf holding them all.
    fn brute(entries: &[CylinderEntry], motion: &FreeFlight, dt: f64) -> f64 {
        let tree = CylinderTree {
            entries: entries.to_vec(),
            nodes: vec![Node::Leaf {
                aabb: union(entries.iter().map(|e| e.aabb)),
                start: 0,
                count: entries.len() as u32,
            }],
        };
        tree.time_to_enter(motion, dt, f64::INFINITY, 0.0)
    }

    #[test]
    fn lesser_and_greater_are_min_and_max_wherever_the_first_is_a_number() {
        let values = [f64::NEG_INFINITY, -2.5, -0.0, 0.0, 1e-300, 3.0, f64::INFINITY, f64::NAN];
        for a in values.into_iter().filter(|a| !a.is_nan()) {
            for b in values {
                assert_eq!(lesser(a, b), a.min(b), "lesser({a}, {b})");
                assert_eq!(greater(a, b), a.max(b), "greater({a}, {b})");
            }
        }
    }

    #[test]
    fn overlaps_and_entry_bounds_match_a_linear_scan() {
        let entries: Vec<_> = (0..200).map(|k| bar(k, k as f64 * 0.15)).collect();
        let tree = CylinderTree::new(entries.clone());
        let g = DVec3::new(0.0, -9.81, 0.0);
        for k in 0..500 {
            let p = DVec3::new(k as f64 * 0.061 - 1.0, (k % 7) as f64 * 0.4 - 1.2, (k % 5) as f64 * 0.02 - 0.04);
            let v = DVec3::new((k % 3) as f64 - 1.0, (k % 4) as f64 * 2.0 - 3.0, (k % 11) as f64 - 5.0);
            for foresight in
                [FlightAssumption::DragFree, FlightAssumption::Dragged, FlightAssumption::Parabola { dt_s: 1e-3 }]
            {
                let motion = FreeFlight::new(p, v, g, foresight);
                let exact = brute(&entries, &motion, 1e-3);
                // Never above the exact minimum (it is a lower bound still), and not far below it.
                let tree_bound = tree.time_to_enter(&motion, 1e-3, f64::INFINITY, 0.0);
                assert!(tree_bound <= exact, "at {p}: {tree_bound} above {exact}");
                assert!(tree_bound >= 0.5 * exact - 2e-3, "at {p}: {tree_bound} far below {exact}");
                // Stopping early never reports a bound above the exact one, nor one below what was asked for.
                let early = tree.time_to_enter(&motion, 1e-3, f64::INFINITY, 0.01);
                assert!(early <= exact && (early <= 0.01 || early == tree_bound));
                // A smaller bound passed in comes back when nothing is sooner.
                let given = exact.min(0.5) * 0.5;
                assert!(tree.time_to_enter(&motion, 1e-3, given, 0.0) <= given.min(exact));
            }
            let seg = Aabb::of_segment(p, p + DVec3::new(0.2, 0.0, 0.05));
            let mut found: Vec<u32> = Vec::new();
            tree.for_each_overlap(&seg, |e| found.push(e.surface));
            found.sort();
            let expected: Vec<u32> = entries.iter().filter(|e| e.aabb.overlaps(&seg)).map(|e| e.surface).collect();
            assert_eq!(found, expected);
        }
    }

    #[test]
    fn no_chord_overlaps_a_box_before_the_entry_bound() {
        // Parabolas from many starts toward a bar's box, flown in 1 ms chords: every chord that ends before
        // the bound keeps its box clear of the bar's box, and the bound is not far below the first overlap.
        let b = bar(0, 0.0).aabb;
        let g = DVec3::new(0.0, -9.81, 0.0);
        let (mut tight, mut hits) = (0, 0);
        for k in 0..2000 {
            let f = k as f64;
            let p = DVec3::new((f * 0.37).sin() * 0.05, 0.2 + (f * 0.11).cos() * 0.5, 0.3 + (f * 0.23).sin() * 0.25);
            let v = DVec3::new((f * 0.7).cos() * 0.3, (f * 0.3).sin() * 4.0, -(f * 0.05).sin().abs() * 20.0 - 1.0);
            let motion = FreeFlight::new(p, v, g, FlightAssumption::DragFree);
            let bound = motion.box_time(&b);
            let dt = 1e-3;
            let mut first_overlap = None;
            for step in 0..2000 {
                let (t0, t1) = (step as f64 * dt, (step + 1) as f64 * dt);
                let at = |t: f64| p + v * t + g * (0.5 * t * t);
                if Aabb::of_segment(at(t0), at(t1)).overlaps(&b) {
                    first_overlap = Some(t1);
                    break;
                }
            }
            if let Some(t1) = first_overlap {
                hits += 1;
                assert!(t1 >= bound, "chord ending at {t1} overlaps before the bound {bound} (start {p}, v {v})");
                if t1 - bound < 2.0 * dt {
                    tight += 1;
                }
            }
        }
        // Most of these cross the bar's box head-on, where the per-axis bound is all but exact.
        assert!(hits > 200 && tight * 10 > hits * 8, "{tight} of {hits} overlaps within two steps of the bound");
    }

    #[test]
    fn the_yes_no_answers_agree_with_the_times() {
        let g = DVec3::new(0.0, -9.81, 0.0);
        let b = Aabb { min: DVec3::new(-0.1, 0.9, -0.02), max: DVec3::new(0.1, 1.1, 0.02) };
        let mut checked = 0;
        for k in 0..20_000 {
            let f = k as f64;
            let p = DVec3::new((f * 0.37).sin(), 1.0 + (f * 0.11).cos(), (f * 0.23).sin());
            let v = DVec3::new((f * 0.7).cos() * 5.0, (f * 0.3).sin() * 5.0, (f * 0.05).sin() * 20.0);
            let m = FreeFlight::new(
                p,
                v,
                g,
                if k % 2 == 0 { FlightAssumption::DragFree } else { FlightAssumption::Dragged },
            );
            let t_box = m.box_time(&b);
            for t in [0.001, 0.01, 0.05, 0.2] {
                // Away from equality (where rounding may go either way) the two must agree.
                if (t_box - t).abs() > 1e-9 * t {
                    assert_eq!(m.reaches_within(&b, t), t_box <= t, "p {p} v {v} t {t} box time {t_box}");
                    checked += 1;
                }
            }
            let (d, toward) = (p.x.abs() + 0.01, v.x);
            assert_eq!(m.gap_time_below(d, toward, 9.81, 0.05), m.gap_time(d, toward, 9.81).min(0.05));
        }
        assert!(checked > 70_000);
    }

    #[test]
    fn moving_away_without_drag_is_never_reached_and_with_drag_is_bounded_by_the_closing_part() {
        let b = Aabb { min: DVec3::new(-1.0, -1.0, -1.0), max: DVec3::new(1.0, 1.0, 1.0) };
        // Above the box, moving up with gravity along x only: the y gap never closes.
        let sideways = DVec3::new(-9.81, 0.0, 0.0);
        let m =
            FreeFlight::new(DVec3::new(0.0, 2.0, 0.0), DVec3::new(0.0, 3.0, 0.0), sideways, FlightAssumption::DragFree);
        assert_eq!(m.box_time(&b), f64::INFINITY);
        // Above it moving up under downward gravity: it comes back (3/9.81 up, then falls 1 m + the climb).
        let down = DVec3::new(0.0, -9.81, 0.0);
        let m = FreeFlight::new(DVec3::new(0.0, 2.0, 0.0), DVec3::new(0.0, 3.0, 0.0), down, FlightAssumption::DragFree);
        let t = 2.0 * 1.0 / (-3.0 + (9.0f64 + 2.0 * 9.81).sqrt());
        assert!((m.box_time(&b) - t).abs() < 1e-12);
        // With drag the upward speed counts as zero (drag may stop it sooner): free fall over 1 m.
        let m = FreeFlight::new(DVec3::new(0.0, 2.0, 0.0), DVec3::new(0.0, 3.0, 0.0), down, FlightAssumption::Dragged);
        assert!((m.box_time(&b) - (2.0 / 9.81f64).sqrt()).abs() < 1e-12);
        assert_eq!(FreeFlight::new(DVec3::ZERO, DVec3::X, down, FlightAssumption::DragFree).box_time(&b), 0.0);
    }

    /// Whether the segment `a -> b` meets the box (slab test).
    fn segment_meets_box(a: DVec3, b: DVec3, bx: &Aabb) -> bool {
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for k in 0..3 {
            let d = b[k] - a[k];
            if d == 0.0 {
                if a[k] < bx.min[k] || a[k] > bx.max[k] {
                    return false;
                }
                continue;
            }
            let (u, w) = ((bx.min[k] - a[k]) / d, (bx.max[k] - a[k]) / d);
            t0 = t0.max(u.min(w));
            t1 = t1.min(u.max(w));
        }
        t0 <= t1
    }

    #[test]
    fn no_chord_meets_a_box_before_the_exact_entry_and_the_entry_is_at_most_a_step_early() {
        // A small box under the apex of parabolas that pass just over it: at 20 ms the chords sag half a
        // millimetre below the arc and cut the box where the arc itself clears it. Gravity along Y, and off the axes.
        let dt = 0.02;
        let b = Aabb { min: DVec3::new(-0.01, -0.05, -0.01), max: DVec3::new(0.01, 0.0, 0.01) };
        for g in [DVec3::new(0.0, -9.81, 0.0), DVec3::new(2.0, -9.0, 3.0)] {
            let (mut met, mut cleared_by_arc, mut tight) = (0, 0, 0);
            for k in 0..4000 {
                let f = k as f64;
                // Apex over the box at a height of -1 mm .. +2 mm above its top, at a random time.
                let v = DVec3::new(1.0 + (f * 0.37).sin().abs() * 2.0, 2.0 + (f * 0.11).cos(), (f * 0.23).sin() * 2.0);
                let t_apex = v.y / -g.y;
                let apex = DVec3::new(
                    (f * 0.71).sin() * 0.008,
                    -0.001 + 0.003 * ((f * 0.13).sin() * 0.5 + 0.5),
                    (f * 0.53).cos() * 0.008,
                );
                // Start where the flight reaches that apex (for oblique gravity, near it).
                let p = apex - v * t_apex - g * (0.5 * t_apex * t_apex);
                let at = |t: f64| p + v * t + g * (0.5 * t * t);
                let motion = FreeFlight::new(p, v, g, FlightAssumption::Parabola { dt_s: dt });
                let entry = motion.entry_within(&b, f64::INFINITY);
                let first = (0..100).map(|s| s as f64 * dt).find(|&t0| segment_meets_box(at(t0), at(t0 + dt), &b));
                let arc_inside = (0..20_000).map(|s| s as f64 * 1e-4).find(|&t| b.contains(at(t)));
                if let Some(t0) = first {
                    met += 1;
                    assert!(
                        entry <= t0 + dt,
                        "g {g}: chord ending at {} meets the box before the entry {entry}",
                        t0 + dt
                    );
                    cleared_by_arc += usize::from(arc_inside.is_none());
                }
                // Against the box as widened for the chords' sag: a lower bound (no sample before it is
                // inside), and at most a step early (within a step after it the arc comes within the
                // sampling's reach of the box: a pass can be briefer than any sampling).
                let margin = motion.chord_margin.unwrap();
                let wide = Aabb { min: b.min - margin, max: b.max + margin };
                if let Some(t) = (0..20_000).map(|s| s as f64 * 1e-4).find(|&t| wide.contains(at(t))) {
                    assert!(entry <= t, "g {g}: entry {entry} after the first time inside {t}");
                    let near = (0..=1000).map(|s| wide.gap(at(entry + s as f64 * dt / 1000.0)).length());
                    let near = near.fold(f64::INFINITY, f64::min);
                    assert!(near < 1e-4, "g {g}: entry {entry} more than a step early ({near} m off), p {p} v {v}");
                    assert!(arc_inside.is_none_or(|inside| inside >= t));
                    tight += 1;
                }
            }
            assert!(
                met > 1000 && cleared_by_arc > 100 && tight > 500,
                "g {g}: {met} met, {cleared_by_arc} by chord only, {tight} inside"
            );
        }
    }
}
