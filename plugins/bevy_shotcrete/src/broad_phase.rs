//! A bounding-volume hierarchy over the cylinder surfaces (bars, pipes, linings), so that a rebar mesh of
//! hundreds of bars costs a particle a few box tests rather than one test per bar.
//!
//! Two queries: which cylinders' boxes a segment's box overlaps (for the exact test), and a lower bound on
//! the time before a particle can strike any cylinder (for the free-flight bound that lets a particle skip
//! collision tests, [`crate::surface::SurfaceIndex::time_to_reach`]). The time bound works per axis: to
//! enter a box a particle must close its gap on every axis it lies outside of, each at the speed and
//! acceleration of that axis alone ([`FreeFlight::box_time`]), so a particle crossing the plane of a mesh
//! between its bars, or falling parallel to them, gets a long bound although a bar is near.

use bevy::math::DVec3;

use crate::geometry::Aabb;

/// One cylinder as the tree sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CylinderEntry {
    /// Index of the surface in [`crate::surface::SurfaceIndex::surfaces`].
    pub surface: u32,
    pub aabb: Aabb,
    pub origin: DVec3,
    /// Unit axis.
    pub axis: DVec3,
    pub radius: f64,
    pub half_length: f64,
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

fn union(boxes: impl Iterator<Item = Aabb>) -> Aabb {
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

    /// Calls `f` with every cylinder whose box overlaps `seg`.
    #[inline]
    pub fn for_each_overlap(&self, seg: &Aabb, mut f: impl FnMut(&CylinderEntry)) {
        if self.nodes.is_empty() {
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
    /// ([`FreeFlight::box_time`]) and the time to cover the distance to its infinite wall at the full
    /// speed bound (less one step `dt` from outside, where a chord between two points outside can cut it;
    /// none from inside, the solid cylinder being convex). A node's box bounds every cylinder below it; a
    /// node whose bound is within a step or an eighth of the best found is not opened (the result may be
    /// that much lower than the exact minimum, never higher).
    pub fn time_to_enter(&self, motion: &FreeFlight, dt: f64, mut best: f64, enough: f64) -> f64 {
        if self.nodes.is_empty() {
            return best;
        }
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            // Nothing below can be entered before the best bound found: nothing to learn here. (A yes/no
            // answer needs no square root; the times themselves are worked out only where they count.)
            if !motion.reaches_within(node.aabb(), best) {
                continue;
            }
            // Close enough: looking deeper could raise the bound by less than a step or an eighth, not
            // worth the visit; the node's own bound stands for everything below it.
            let close = if best.is_finite() { best - dt.max(0.125 * best) } else { f64::INFINITY };
            if close <= 0.0 || !motion.reaches_within(node.aabb(), close) {
                best = best.min(motion.box_time(node.aabb()));
                if best <= enough {
                    return best;
                }
                continue;
            }
            match *node {
                Node::Leaf { start, count, .. } => {
                    for e in &self.entries[start as usize..(start + count) as usize] {
                        if !motion.reaches_within(&e.aabb, best) {
                            continue;
                        }
                        let t_box = motion.box_time(&e.aabb);
                        let r = motion.p - e.origin;
                        let a = r.dot(e.axis);
                        let w = (r - e.axis * a).length();
                        let t_wall = if w < e.radius && a.abs() < e.half_length {
                            reach(e.radius - w, motion.speed, motion.accel)
                        } else {
                            let gap = e.aabb.gap(motion.p).length();
                            reach(gap.max((w - e.radius).abs()), motion.speed, motion.accel) - dt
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

/// What free-flight bounds know of a particle: where it is, how fast it goes, and how its velocity may
/// change. Each velocity component changes by at most the matching component of `|g|` per second (true of
/// the exact flight with any drag, and of explicit Euler without drag); with drag the change can also
/// slow a component down, so only its closing part counts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreeFlight {
    pub p: DVec3,
    pub v: DVec3,
    /// Per-axis magnitude of gravity.
    pub g_abs: DVec3,
    /// `|v|` and `|g|`, for distance bounds.
    pub speed: f64,
    pub accel: f64,
    /// No drag: the velocity is exactly `v + g t`, so a component moving away counts as negative closing
    /// speed (gravity must first turn it round).
    pub drag_free: bool,
}

impl FreeFlight {
    pub fn new(p: DVec3, v: DVec3, g: DVec3, drag_free: bool) -> Self {
        Self { p, v, g_abs: g.abs(), speed: v.length(), accel: g.length(), drag_free }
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
        if self.can_close_within(d, toward, a, t) { t.min(self.gap_time(d, toward, a)) } else { t }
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
    fn overlaps_and_entry_bounds_match_a_linear_scan() {
        let entries: Vec<_> = (0..200).map(|k| bar(k, k as f64 * 0.15)).collect();
        let tree = CylinderTree::new(entries.clone());
        let g = DVec3::new(0.0, -9.81, 0.0);
        for k in 0..500 {
            let p = DVec3::new(k as f64 * 0.061 - 1.0, (k % 7) as f64 * 0.4 - 1.2, (k % 5) as f64 * 0.02 - 0.04);
            let v = DVec3::new((k % 3) as f64 - 1.0, (k % 4) as f64 * 2.0 - 3.0, (k % 11) as f64 - 5.0);
            for drag_free in [true, false] {
                let motion = FreeFlight::new(p, v, g, drag_free);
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
            let motion = FreeFlight::new(p, v, g, true);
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
            let m = FreeFlight::new(p, v, g, k % 2 == 0);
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
        let m = FreeFlight::new(DVec3::new(0.0, 2.0, 0.0), DVec3::new(0.0, 3.0, 0.0), sideways, true);
        assert_eq!(m.box_time(&b), f64::INFINITY);
        // Above it moving up under downward gravity: it comes back (3/9.81 up, then falls 1 m + the climb).
        let down = DVec3::new(0.0, -9.81, 0.0);
        let m = FreeFlight::new(DVec3::new(0.0, 2.0, 0.0), DVec3::new(0.0, 3.0, 0.0), down, true);
        let t = 2.0 * 1.0 / (-3.0 + (9.0f64 + 2.0 * 9.81).sqrt());
        assert!((m.box_time(&b) - t).abs() < 1e-12);
        // With drag the upward speed counts as zero (drag may stop it sooner): free fall over 1 m.
        let m = FreeFlight::new(DVec3::new(0.0, 2.0, 0.0), DVec3::new(0.0, 3.0, 0.0), down, false);
        assert!((m.box_time(&b) - (2.0 / 9.81f64).sqrt()).abs() < 1e-12);
        assert_eq!(FreeFlight::new(DVec3::ZERO, DVec3::X, down, true).box_time(&b), 0.0);
    }
}
