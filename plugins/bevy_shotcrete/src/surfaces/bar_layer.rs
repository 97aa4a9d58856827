//! Layers of parallel bars: the exact free-flight bound for a rebar mesh in a few operations.
//!
//! A rebar grid is two layers of bars, each a row of equal, parallel cylinders side by side in one plane.
//! For such a layer the question "when can this parabola first enter one of its bars?" has a cheap answer
//! that a tree of boxes does not give: the particle must be in the layer's slab (a window of time, or two:
//! up through it and back down), and over that window its position across the bars spans a short range,
//! so a binary search over the bars' sorted positions names the few (usually none) it can meet. A particle
//! crossing a mesh between its bars costs two such look-ups instead of a walk down the tree.
//!
//! The bound is used only where the flight is known to be the exact parabola
//! ([`FlightAssumption::Parabola`](crate::surfaces::broad_phase::FlightAssumption::Parabola)); every bar stays in the tree for the
//! other bounds.
//!
//! A layer also answers the segment test's broad phase ([`BarLayer::for_each_overlap`]): its bars' boxes
//! sorted along the world axis they spread over, the boxes a step's segment overlaps are two binary
//! searches away, where the tree's walk visits a dozen nodes for a segment crossing a mesh.

use bevy::math::DVec3;

use crate::physics::geometry::Aabb;
use crate::surfaces::broad_phase::{CylinderEntry, FreeFlight, first_window, greater, lesser, union};

/// A layer holds at least this many bars; fewer stay in the tree.
const MIN_BARS: usize = 3;

/// An axis with its sign fixed: first clearly non-zero component positive.
fn canonical(u: DVec3) -> DVec3 {
    let first = [u.x, u.y, u.z].into_iter().find(|c| c.abs() > 1e-6).unwrap_or(1.0);
    if first < 0.0 { -u } else { u }
}

/// `u` with components under a millionth set to zero, renormalised.
fn snap(u: DVec3) -> DVec3 {
    let snapped = DVec3::select(u.abs().cmplt(DVec3::splat(1e-6)), DVec3::ZERO, u);
    if snapped == DVec3::ZERO { u } else { snapped.normalize() }
}

/// One coordinate of the parabola along a unit axis, relative to an offset: `a + b t + c t^2 / 2`.
#[derive(Clone, Copy, Debug)]
struct Coordinate {
    a: f64,
    b: f64,
    c: f64,
}

impl Coordinate {
    fn along(motion: &FreeFlight, axis: LayerAxis, offset: f64) -> Self {
        match axis {
            // A finite state's dot product with a world axis is its component, or minus it (up to the sign
            // of a zero; multiplying by one is exact).
            LayerAxis::World(k, sign) => {
                Self { a: motion.p[k] * sign - offset, b: motion.v[k] * sign, c: motion.g[k] * sign }
            }
            LayerAxis::Tilted(axis) => {
                Self { a: motion.p.dot(axis) - offset, b: motion.v.dot(axis), c: motion.g.dot(axis) }
            }
        }
    }

    fn at(&self, t: f64) -> f64 {
        self.a + t * (self.b + 0.5 * self.c * t)
    }

    /// The earliest `s >= t` with the coordinate in `[lo, hi]`, or infinity.
    fn next_inside(&self, lo: f64, hi: f64, t: f64) -> f64 {
        self.window(lo, hi, t).map_or(f64::INFINITY, |w| w.0)
    }

    /// The first interval of times from `t` on with the coordinate in `[lo, hi]`.
    #[inline(always)]
    fn window(&self, lo: f64, hi: f64, t: f64) -> Option<(f64, f64)> {
        let (lo, hi) = (lo - self.a, hi - self.a);
        if self.c != 0.0 {
            return first_window(lo, hi, self.b, self.c, t);
        }
        if self.b == 0.0 {
            return (lo <= 0.0 && hi >= 0.0).then_some((t, f64::INFINITY));
        }
        let (t0, t1) = if self.b > 0.0 { (lo / self.b, hi / self.b) } else { (hi / self.b, lo / self.b) };
        (t <= t1).then_some((greater(t, t0), t1))
    }

    /// Bounds on the value over `[t0, t1]` (`t1` finite): the ends, widened by the most a parabola can
    /// bow away from its chord there, `|c| (t1 - t0)^2 / 8` (no division, and the window is short).
    fn span(&self, t0: f64, t1: f64) -> (f64, f64) {
        let (x0, x1) = (self.at(t0), self.at(t1));
        let bow = 0.125 * self.c.abs() * (t1 - t0) * (t1 - t0);
        // A NaN `x0` (from an overflow) makes both ends NaN, which the caller rejects as it rejects
        // infinite ends; a NaN `x1` leaves the range to `x0`, as `f64::min` and `max` would.
        (lesser(x0, x1) - bow, greater(x0, x1) + bow)
    }
}

/// One of a layer's three axes: a world axis or its opposite (`sign` 1 or -1: the usual grid, set square
/// to the world), or any unit vector.
#[derive(Clone, Copy, Debug, PartialEq)]
enum LayerAxis {
    World(usize, f64),
    Tilted(DVec3),
}

impl LayerAxis {
    /// The unit vector (the look-ups read components instead; the tests compare against it).
    #[cfg(test)]
    fn vector(self) -> DVec3 {
        match self {
            LayerAxis::World(k, sign) => [DVec3::X, DVec3::Y, DVec3::Z][k] * sign,
            LayerAxis::Tilted(u) => u,
        }
    }

    fn of(u: DVec3) -> Self {
        let unit = |k: usize| [DVec3::X, DVec3::Y, DVec3::Z][k];
        let world = (0..3).find_map(|k| [1.0, -1.0].into_iter().find(|&sign| u == unit(k) * sign).map(|s| (k, s)));
        world.map_or(LayerAxis::Tilted(u), |(k, sign)| LayerAxis::World(k, sign))
    }
}

/// Parallel bars of one radius and length, their axes in one plane.
#[derive(Clone, Debug, PartialEq)]
pub struct BarLayer {
    /// Normal to the plane, across the bars in the plane, and along them (unit, right-handed with the
    /// normal last: `along x across = normal`), as the look-ups read them.
    axes: [LayerAxis; 3],
    /// `normal . x` of the plane and `along . x` of the bars' centres.
    plane: f64,
    centre: f64,
    radius: f64,
    half_length: f64,
    /// How far any bar strays from this ideal (rounding of its pose), added to every box.
    slack: f64,
    /// `across . x` of each bar's axis, ascending.
    positions: Vec<f64>,
    /// `1 / spacing` when the bars are evenly spaced (to within the slack), for a look-up without search.
    inv_spacing: Option<f64>,
    /// The index of the last bar, `positions.len() - 1`, as a float (converted once).
    last_bar: f64,
    /// The bars' boxes, for the segment test.
    sweep: BarSweep,
}

/// A layer's bars sorted by the low end of their boxes along the world axis the boxes spread over most.
/// A box overlapping a segment's box starts at or below the segment's high end and, no box being longer
/// than `reach` on that axis, at or above its low end less `reach`: two binary searches name a few bars,
/// and their boxes are then tested as the tree tests them, so that the same bars pass.
#[derive(Clone, Debug, PartialEq)]
struct BarSweep {
    axis: usize,
    /// The boxes' low ends along `axis`, ascending, and the bars in that order.
    lows: Vec<f64>,
    bars: Vec<CylinderEntry>,
    /// Twice the longest box along `axis` (a margin for the rounding of the search's low end).
    reach: f64,
    /// The box around them all.
    bounds: Aabb,
}

impl BarSweep {
    fn new(bars: &[CylinderEntry]) -> Self {
        let bounds = union(bars.iter().map(|e| e.aabb));
        let centre = |e: &CylinderEntry, k: usize| 0.5 * (e.aabb.min[k] + e.aabb.max[k]);
        let spread = |k: usize| {
            let (lo, hi) = bars
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), e| (lo.min(centre(e, k)), hi.max(centre(e, k))));
            hi - lo
        };
        let axis = (0..3).max_by(|&a, &b| spread(a).total_cmp(&spread(b))).unwrap_or(0);
        let mut bars = bars.to_vec();
        bars.sort_by(|a, b| a.aabb.min[axis].total_cmp(&b.aabb.min[axis]).then(a.surface.cmp(&b.surface)));
        let longest = bars.iter().map(|e| e.aabb.max[axis] - e.aabb.min[axis]).fold(0.0, f64::max);
        Self { axis, lows: bars.iter().map(|e| e.aabb.min[axis]).collect(), bars, reach: 2.0 * longest, bounds }
    }

    #[inline]
    fn for_each_overlap(&self, seg: &Aabb, mut f: impl FnMut(&CylinderEntry)) {
        if !self.bounds.overlaps(seg) {
            return;
        }
        let k = self.axis;
        let (lo, hi) = (seg.min[k] - self.reach, seg.max[k]);
        let first = self.lows.partition_point(|&x| x < lo);
        let last = self.lows.partition_point(|&x| x <= hi).max(first);
        for e in &self.bars[first..last] {
            if e.aabb.overlaps(seg) {
                f(e);
            }
        }
    }
}

impl BarLayer {
    /// Splits cylinders into layers and the rest: bars of equal radius, length and axial centre with
    /// parallel axes lying side by side in one plane (up to the rounding of their poses), at least three to a layer.
    pub fn group(cylinders: Vec<CylinderEntry>) -> (Vec<BarLayer>, Vec<CylinderEntry>) {
        use std::collections::BTreeMap;
        // Keys to a millionth: rounding in the poses stays inside one key (almost always: a group split at
        // a key's edge is two smaller layers, or bars left in the tree).
        let q = |x: f64| (x * 1e6).round() as i64;
        let mut groups: BTreeMap<[i64; 6], Vec<CylinderEntry>> = BTreeMap::new();
        for e in cylinders {
            let u = canonical(e.axis);
            let key = [q(u.x), q(u.y), q(u.z), q(e.radius), q(e.half_length), q(e.origin.dot(u) * 1e-3)];
            groups.entry(key).or_default().push(e);
        }
        let (mut layers, mut rest) = (Vec::new(), Vec::new());
        for (_, bars) in groups {
            match Self::from_bars(&bars) {
                Some(layer) => layers.push(layer),
                None => rest.extend(bars),
            }
        }
        (layers, rest)
    }

    /// A layer of `bars` (already parallel, of equal size) if their axes lie in one plane. Poses come
    /// through `f32` transforms, so bars stray from the ideal layer by rounding: the largest stray (off
    /// the plane, along the axis, or by a tilt of the axis over the bar's length) is kept as `slack` and
    /// widens every box, and a layer whose slack exceeds a hundredth of the radius is not made.
    fn from_bars(bars: &[CylinderEntry]) -> Option<BarLayer> {
        if bars.len() < MIN_BARS {
            return None;
        }
        // Frames within a millionth of the world axes are snapped to them (the tilt joins the slack), so
        // that gravity along a world axis has no part along the others: each coordinate stays linear or
        // quadratic as it truly is, and linear ones need no square root.
        let along = snap(canonical(bars[0].axis.normalize()));
        let foot = |e: &CylinderEntry| e.origin - along * e.origin.dot(along);
        let base = foot(&bars[0]);
        let far = bars.iter().map(|e| foot(e) - base).max_by(|a, b| a.length().total_cmp(&b.length()))?;
        if far.length() <= 4.0 * bars[0].radius {
            return None;
        }
        let across = snap(far.normalize());
        let across = (across - along * across.dot(along)).normalize();
        let normal = along.cross(across).normalize();
        let (plane, centre) = (base.dot(normal), bars[0].origin.dot(along));
        let (radius, half_length) = (bars[0].radius, bars[0].half_length);
        // How far a bar can stick out of the ideal box on any of its axes: the strays add up (a bar off the
        // plane, tilted and thicker sticks out by all three), so their sum, the largest over the bars.
        let mut slack: f64 = 0.0;
        for e in bars {
            let tilt = (canonical(e.axis.normalize()) - along).length() * (e.half_length + e.radius);
            let off_plane = (e.origin.dot(normal) - plane).abs();
            let off_centre = (e.origin.dot(along) - centre).abs();
            let size = (e.radius - radius).abs() + (e.half_length - half_length).abs();
            let stray = tilt + off_plane + off_centre + size;
            if !stray.is_finite() {
                return None;
            }
            slack = slack.max(stray);
        }
        if slack > 0.01 * radius {
            return None;
        }
        let mut positions: Vec<f64> = bars.iter().map(|e| e.origin.dot(across)).collect();
        positions.sort_by(f64::total_cmp);
        let n = positions.len();
        let spacing = (positions[n - 1] - positions[0]) / (n - 1) as f64;
        // Evenly spaced to within a hundredth of the radius (a grid's bars, up to rounding): that stray
        // joins the slack.
        let uneven = positions.iter().enumerate().map(|(k, &x)| (x - (positions[0] + k as f64 * spacing)).abs());
        let uneven = uneven.fold(0.0, f64::max);
        let even = spacing > 0.0 && uneven.is_finite() && uneven <= 0.01 * radius;
        let inv_spacing = even.then(|| 1.0 / spacing);
        let slack = if even { slack + uneven } else { slack };
        let axes = [LayerAxis::of(normal), LayerAxis::of(across), LayerAxis::of(along)];
        Some(BarLayer {
            axes,
            plane,
            centre,
            radius,
            half_length,
            slack,
            positions,
            inv_spacing,
            last_bar: (n - 1) as f64,
            sweep: BarSweep::new(bars),
        })
    }

    pub fn bar_count(&self) -> usize {
        self.positions.len()
    }

    /// Calls `f` with every bar of the layer whose box overlaps `seg` (the bars the tree's
    /// [`crate::surfaces::broad_phase::CylinderTree::for_each_overlap`] names, in another order).
    #[inline]
    pub fn for_each_overlap(&self, seg: &Aabb, f: impl FnMut(&CylinderEntry)) {
        self.sweep.for_each_overlap(seg, f);
    }

    /// A lower bound on the time before the parabola of `motion` (which must carry a chord margin,
    /// [`crate::surfaces::broad_phase::FlightAssumption::Parabola`]) can be inside the box of any bar of the layer (each bar
    /// boxed in its own frame: its length by its diameter twice), if that is below `best`; else `best`.
    /// Boxes are widened by the chord's sag and the rounding margin, so no chord of a step touches a bar
    /// before the bound. At most one step early where the look-up finds at most four bars over a window
    /// of the slab (each is then solved exactly); otherwise the window's start.
    pub fn time_to_enter(&self, motion: &FreeFlight, best: f64) -> f64 {
        if motion.chord_margin.is_none() || !(motion.p.is_finite() && motion.v.is_finite() && motion.g.is_finite()) {
            return 0.0;
        }
        self.time_to_enter_finite(motion, best)
    }

    /// [`BarLayer::time_to_enter`] for a finite state with a chord margin (as
    /// [`crate::surfaces::surface::SurfaceIndex::time_to_reach_from`] has checked).
    #[inline]
    pub(crate) fn time_to_enter_finite(&self, motion: &FreeFlight, mut best: f64) -> f64 {
        // The chord strays from the parabola along gravity, which need not lie along a world axis or a
        // layer axis: its whole sag, not the largest per-axis part of it.
        let m = motion.chord_sag_m + self.slack;
        let (r, h) = (self.radius + m, self.half_length + m);
        let [normal, across, along] = self.axes;
        let d = Coordinate::along(motion, normal, self.plane);
        let c = Coordinate::along(motion, across, 0.0);
        let s = Coordinate::along(motion, along, self.centre);
        if d.c == 0.0 {
            // Gravity along the plane: a straight crossing of the slab, one window.
            return match d.window(-r, r, 0.0) {
                Some(window) => self.bound_in_window(&d, &c, &s, (r, h), window, best).unwrap_or_else(|b| b),
                None => best,
            };
        }
        // At most two windows in the slab (up through it, back down): the third look finds none. Should the
        // passes run out, everything before `from` has been looked at, so `from` is a bound.
        let mut from = 0.0;
        for _ in 0..3 {
            let Some((t0, t1)) = d.window(-r, r, from) else { return best };
            match self.bound_in_window(&d, &c, &s, (r, h), (t0, t1), best) {
                Ok(b) => best = b,
                Err(done) => return done,
            }
            // Past this window (a window holding `from` would come back starting at `from`, so none is
            // skipped).
            from = t1 + f64::EPSILON * t1 + f64::MIN_POSITIVE;
        }
        lesser(best, from)
    }

    /// The bound given by one window `(t0, t1)` in the slab: `Ok` with the best so far if later windows
    /// may still lower it, `Err` with the final answer if none can (the window starts at or after `best`,
    /// or never ends, or holds too many bars to solve one by one).
    #[inline(always)]
    fn bound_in_window(
        &self,
        d: &Coordinate,
        c: &Coordinate,
        s: &Coordinate,
        (r, h): (f64, f64),
        (t0, t1): (f64, f64),
        mut best: f64,
    ) -> Result<f64, f64> {
        if t0.is_nan() {
            return Err(0.0);
        }
        if t0 >= best {
            return Err(best);
        }
        if !t1.is_finite() {
            // Moving in the plane of the layer for good: the window's start is the bound.
            return Err(t0);
        }
        let (s_lo, s_hi) = s.span(t0, t1);
        let (c_lo, c_hi) = c.span(t0, t1);
        if !(s_lo.is_finite() && s_hi.is_finite() && c_lo.is_finite() && c_hi.is_finite()) {
            // Overflow over an enormous window: no answer but the window's start.
            return Err(lesser(best, t0));
        }
        if s_hi >= -h && s_lo <= h {
            let (first, last) = self.bars_between(c_lo - r, c_hi + r);
            if last.saturating_sub(first) > 4 {
                return Err(lesser(best, t0));
            }
            for &x in &self.positions[first..last] {
                best = lesser(best, self.bar_entry(d, c, s, x, (r, h), (t0, t1)));
            }
        }
        Ok(best)
    }

    /// The bars (as a range of indices into `positions`) whose axes lie in `[lo, hi]`, or a few more.
    #[inline]
    fn bars_between(&self, lo: f64, hi: f64) -> (usize, usize) {
        let n = self.positions.len();
        match self.inv_spacing {
            Some(inv) => {
                // Positions are x0 + k spacing to within the slack: widened by it, the ideal positions
                // name every bar whose real one is in range (rounding of the index is far below it).
                let x0 = self.positions[0];
                let (a, b) = ((lo - self.slack - x0) * inv, (hi + self.slack - x0) * inv);
                let last_bar = self.last_bar;
                if !(a <= last_bar && b >= 0.0) {
                    return (0, 0);
                }
                // ceil(a) and floor(b) + 1, clamped to the bars (signed casts: no library call; both are
                // finite here and `b` is not negative, so truncation through `i64` is its floor).
                let first = if a <= 0.0 { 0 } else { (a as i64 + i64::from(a > (a as i64) as f64)) as usize };
                let last = if b >= last_bar { n } else { b as i64 as usize + 1 };
                (first, last)
            }
            None => (self.positions.partition_point(|&x| x < lo), self.positions.partition_point(|&x| x <= hi)),
        }
    }

    /// The first time in `[t0, t1]` (a window in the slab) at which the parabola is inside the widened box
    /// of the bar at `across`, or infinity; a lower bound if the passes stop before it settles.
    fn bar_entry(
        &self,
        d: &Coordinate,
        c: &Coordinate,
        s: &Coordinate,
        x: f64,
        (r, h): (f64, f64),
        (t0, t1): (f64, f64),
    ) -> f64 {
        let mut t = t0;
        for _ in 0..4 {
            let before = t;
            t = c.next_inside(x - r, x + r, t);
            t = s.next_inside(-h, h, t);
            t = d.next_inside(-r, r, t);
            if t > t1 {
                return f64::INFINITY;
            }
            if t == before {
                break;
            }
        }
        t
    }
}

/// Two layers of one mesh whose normals lie along the same world axis, gravity square to it (a mesh
/// standing upright, as a wall's reinforcement does). A particle crossing the mesh is inside both layers'
/// slabs over one short window of time, and over that window its position along the other two world axes
/// spans a short range: where no bar of either layer lies within reach of those ranges, neither layer can
/// be entered, and one window and two spans settle both layers (each layer alone works out its own window
/// and spans). Where a bar may be in reach, the layers' own bounds are taken. Only evenly spaced layers
/// of world axes are paired (a grid's, up to rounding), so that each is read in world coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct BarGrid {
    /// The two layers, as indices into the list they were paired from.
    pub layers: [usize; 2],
    /// The world axis of the normals.
    normal: usize,
    /// Both slabs along that axis (each bar's radius and slack out from its plane), before the chord's sag.
    low: f64,
    high: f64,
    /// The two world axes square to the normal.
    plane_axes: [usize; 2],
    /// Each layer as the look-up reads it.
    rows: [GridRow; 2],
}

/// One layer of a [`BarGrid`] in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
struct GridRow {
    /// Which of the grid's `plane_axes` runs across the bars (the other runs along them).
    across: usize,
    /// The bars' centre along their axis, and the lowest bar's position across, in world coordinates.
    centre: f64,
    first_bar: f64,
    inv_spacing: f64,
    last_bar: f64,
    radius: f64,
    half_length: f64,
    slack: f64,
}

impl GridRow {
    /// The row of `layer` (with world axes `frame`), if it is evenly spaced.
    fn of(layer: &BarLayer, frame: WorldFrame, plane_axes: [usize; 2]) -> Option<Self> {
        let inv_spacing = layer.inv_spacing?;
        let [_, (across_axis, across_sign), (_, along_sign)] = frame;
        let n = layer.positions.len();
        // `sign * x` of the layer read in world coordinates: flipped where the sign is negative (exactly).
        let first_bar = if across_sign > 0.0 { layer.positions[0] } else { -layer.positions[n - 1] };
        Some(GridRow {
            across: usize::from(across_axis == plane_axes[1]),
            centre: along_sign * layer.centre,
            first_bar,
            inv_spacing,
            last_bar: layer.last_bar,
            radius: layer.radius,
            half_length: layer.half_length,
            slack: layer.slack,
        })
    }

    /// Whether any bar lies in `[lo, hi]` across (widened by the slack): where
    /// [`BarLayer::bars_between`] names any, this says so (from the ideal positions, as that does).
    #[inline]
    fn any_bar_between(&self, lo: f64, hi: f64) -> bool {
        let (a, b) = (
            (lo - self.slack - self.first_bar) * self.inv_spacing,
            (hi + self.slack - self.first_bar) * self.inv_spacing,
        );
        // An index k with a <= k <= b among 0..=last_bar: the floor of the highest candidate is one.
        let (a, b) = (greater(a, 0.0), lesser(b, self.last_bar));
        b >= 0.0 && a <= self.last_bar && a <= b as i64 as f64
    }
}

/// A margin for rounding where [`BarGrid`] compares in world coordinates what a layer compares in its own
/// (`sign * x - offset`): far above the rounding of either, far below anything a bound could notice.
fn grid_margin(x: f64) -> f64 {
    1e-9 * (1.0 + x.abs())
}

/// A layer's three axes as world axes and signs, if they all are.
type WorldFrame = [(usize, f64); 3];

impl BarGrid {
    /// Pairs up evenly spaced layers whose axes are all world axes and whose normals lie along the same
    /// one (each layer with the first later one it pairs with). Layers left over are bounded alone.
    pub fn pair(layers: &[BarLayer]) -> (Vec<BarGrid>, Vec<usize>) {
        let world = |l: &BarLayer| -> Option<WorldFrame> {
            match l.axes {
                [LayerAxis::World(n, ns), LayerAxis::World(c, cs), LayerAxis::World(a, als)]
                    if l.inv_spacing.is_some() =>
                {
                    Some([(n, ns), (c, cs), (a, als)])
                }
                _ => None,
            }
        };
        let frames: Vec<Option<WorldFrame>> = layers.iter().map(world).collect();
        let mut taken = vec![false; layers.len()];
        let (mut grids, mut lone) = (Vec::new(), Vec::new());
        for i in 0..layers.len() {
            if taken[i] {
                continue;
            }
            taken[i] = true;
            let Some(fi) = frames[i] else {
                lone.push(i);
                continue;
            };
            let Some(j) = (i + 1..layers.len()).find(|&j| !taken[j] && frames[j].is_some_and(|fj| fj[0].0 == fi[0].0))
            else {
                lone.push(i);
                continue;
            };
            taken[j] = true;
            let fj = frames[j].expect("paired with a world frame");
            // Each slab in world coordinates along the normal's axis: `sign * x` within the plane's reach.
            let slab = |l: &BarLayer, sign: f64| {
                let (lo, hi) = (l.plane - l.radius - l.slack, l.plane + l.radius + l.slack);
                if sign > 0.0 { (lo, hi) } else { (-hi, -lo) }
            };
            let (a, b) = (slab(&layers[i], fi[0].1), slab(&layers[j], fj[0].1));
            let normal = fi[0].0;
            let plane_axes = [(normal + 1) % 3, (normal + 2) % 3];
            // (Both are evenly spaced, so both have rows.)
            let (Some(first), Some(second)) =
                (GridRow::of(&layers[i], fi, plane_axes), GridRow::of(&layers[j], fj, plane_axes))
            else {
                lone.extend([i, j]);
                continue;
            };
            grids.push(BarGrid {
                layers: [i, j],
                normal,
                low: a.0.min(b.0),
                high: a.1.max(b.1),
                plane_axes,
                rows: [first, second],
            });
        }
        (grids, lone)
    }

    /// Which of the two layers may be entered before `best` by the parabola of `motion` (finite, with a
    /// chord margin), as bits (`1 << i` for `layers[i]`): each layer left out would return `best` from its
    /// own [`BarLayer::time_to_enter_finite`]. Both where that is not settled here (gravity along the
    /// normal, a flight along the planes, spans that overflow).
    #[inline]
    pub(crate) fn in_reach(&self, motion: &FreeFlight, best: f64) -> u8 {
        const BOTH: u8 = 0b11;
        let k = self.normal;
        let (a, b) = (motion.p[k], motion.v[k]);
        if motion.g[k] != 0.0 || b == 0.0 {
            return BOTH;
        }
        let m = motion.chord_sag_m;
        let (low, high) = (self.low - m - grid_margin(self.low), self.high + m + grid_margin(self.high));
        let (t_low, t_high) = ((low - a) / b, (high - a) / b);
        let (t0, t1) = if b > 0.0 { (t_low, t_high) } else { (t_high, t_low) };
        if t1 < 0.0 {
            // The slabs lie behind: no window ahead.
            return 0;
        }
        let t0 = greater(t0, 0.0);
        if t0 >= best {
            return 0;
        }
        if !t1.is_finite() {
            return BOTH;
        }
        // Spans of the two world coordinates the layers read across and along their bars, widened for
        // rounding.
        let span = |axis: usize| {
            let (lo, hi) = Coordinate { a: motion.p[axis], b: motion.v[axis], c: motion.g[axis] }.span(t0, t1);
            let margin = grid_margin(greater(lo.abs(), hi.abs()));
            (lo - margin, hi + margin)
        };
        // (Two calls rather than the array's `map`, which the compiler left out of line.)
        let spans = [span(self.plane_axes[0]), span(self.plane_axes[1])];
        if !spans.iter().all(|(lo, hi)| lo.is_finite() && hi.is_finite()) {
            return BOTH;
        }
        let mut reach = 0;
        for (bit, row) in self.rows.iter().enumerate() {
            let ((c_lo, c_hi), (s_lo, s_hi)) = (spans[row.across], spans[1 - row.across]);
            let lm = m + row.slack;
            let (r, h) = (row.radius + lm, row.half_length + lm);
            let along = s_hi - row.centre >= -h && s_lo - row.centre <= h;
            if along && row.any_bar_between(c_lo - r, c_hi + r) {
                reach |= 1 << bit;
            }
        }
        reach
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::material::MaterialPreset;
    use crate::scene::{Pose, RebarGridSpec};
    use crate::surfaces::broad_phase::FlightAssumption;
    use crate::surfaces::surface::{SpraySurface, SurfaceIndex};
    use bevy::ecs::entity::Entity;
    use bevy::transform::components::GlobalTransform;

    /// The index of a rebar grid's bars, posed through `f32` transforms as a scene spawns them.
    fn grid_index(pose: Pose, size_m: (f64, f64), spacing_m: (f64, f64), bar_diameter_m: f64) -> SurfaceIndex {
        let grid = RebarGridSpec {
            name: "mesh".into(),
            pose,
            size_m,
            spacing_m,
            bar_diameter_m,
            material: "m".into(),
            cell_size_m: 0.01,
            encasement: None,
        };
        let mut index = SurfaceIndex::default();
        for (k, bar) in grid.bars().into_iter().enumerate() {
            let surface = SpraySurface {
                shape: bar.shape.clone(),
                material: MaterialPreset::WetMix.material(),
                cell_size_m: bar.cell_size_m,
            };
            let global = GlobalTransform::from(bar.pose.transform());
            index.surfaces.push(SurfaceIndex::entry(Entity::from_raw_u32(k as u32 + 1).unwrap(), &surface, &global));
        }
        index.refresh_broad_phase();
        index
    }

    fn paper_mesh() -> SurfaceIndex {
        let pose = Pose { translation: (0.0, 1.0, 0.05), ..Default::default() };
        grid_index(pose, (1.8, 1.8), (0.15, 0.15), 0.012)
    }

    #[test]
    fn a_rebar_grid_is_two_evenly_spaced_layers_straying_only_by_rounding() {
        let index = paper_mesh();
        assert_eq!(index.bar_layers.len(), 2);
        assert!(index.unlayered_tree.is_empty());
        for layer in &index.bar_layers {
            assert_eq!(layer.bar_count(), 13);
            assert!(layer.inv_spacing.is_some_and(|inv| (inv * 0.15 - 1.0).abs() < 1e-6));
            assert!(layer.slack < 1e-6, "slack {}", layer.slack);
            // Snapped to the world axes: the normal is exactly along Z, so gravity has no part along it.
            assert_eq!(layer.axes[0].vector().abs(), DVec3::Z);
        }
        // Two bars, or bars in two planes, make no layer.
        let two = grid_index(Pose::default(), (0.1, 0.1), (0.1, 1.0), 0.01);
        assert!(two.bar_layers.iter().all(|l| l.bar_count() >= 3));
    }

    /// Flies parabolas in chords of `dt` and returns, per parabola, the end of the first step whose chord
    /// strikes a bar (the segment test itself) and the bound at the start.
    fn chords_against_bounds(
        index: &SurfaceIndex,
        g: DVec3,
        dt: f64,
        starts: &[(DVec3, DVec3)],
    ) -> Vec<(Option<f64>, f64)> {
        starts
            .iter()
            .map(|&(p, v)| {
                let bound = index.time_to_reach(p, v, g, dt, None, FlightAssumption::Parabola { dt_s: dt });
                let at = |t: f64| p + v * t + g * (0.5 * t * t);
                // Up to 0.3 s, or until the particle is well past the grid's box (then it cannot come back
                // within the horizon faster than it left).
                let past = |q: DVec3| {
                    (0..3).any(|a| q[a] < index.all.unwrap().min[a] - 1.0 || q[a] > index.all.unwrap().max[a] + 1.0)
                };
                let hit = (0..(0.3 / dt) as usize).take_while(|&k| !past(at(k as f64 * dt))).find_map(|k| {
                    let (t0, t1) = (k as f64 * dt, (k + 1) as f64 * dt);
                    crate::surfaces::contact::earliest_hit(index, at(t0), at(t1)).map(|_| t1)
                });
                (hit, bound)
            })
            .collect()
    }

    fn sprays(n: usize, from: DVec3, toward: DVec3, spread: f64, seed: u64) -> Vec<(DVec3, DVec3)> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let jitter =
                    DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                let dir = ((toward - from).normalize() + jitter * spread).normalize();
                (from + jitter * 0.02, dir * rng.random_range(5.0..40.0))
            })
            .collect()
    }

    #[test]
    fn world_axes_are_read_off_and_give_the_bounds_of_the_dot_products() {
        let index = paper_mesh();
        let g = DVec3::new(0.0, -9.81, 0.0);
        let general: Vec<BarLayer> = index
            .bar_layers
            .iter()
            .map(|l| {
                // The paper's grid stands square to the world: every axis is read off as a component.
                assert!(l.axes.iter().all(|a| matches!(a, LayerAxis::World(..))), "{:?}", l.axes);
                BarLayer { axes: l.axes.map(|a| LayerAxis::Tilted(a.vector())), ..l.clone() }
            })
            .collect();
        let mut finite = 0;
        for (p, v) in sprays(3000, DVec3::new(0.0, 1.0, 0.6), DVec3::new(0.0, 1.0, 0.0), 0.4, 11) {
            let motion = FreeFlight::new(p, v, g, FlightAssumption::Parabola { dt_s: 1e-3 });
            for (fast, slow) in index.bar_layers.iter().zip(&general) {
                let (a, b) = (fast.time_to_enter(&motion, f64::INFINITY), slow.time_to_enter(&motion, f64::INFINITY));
                assert_eq!(a, b, "p {p}, v {v}");
                finite += usize::from(a.is_finite());
            }
        }
        assert!(finite > 500, "{finite} finite bounds");
    }

    #[test]
    fn no_chord_strikes_a_bar_before_the_layer_bound_and_threading_particles_sleep() {
        let index = paper_mesh();
        let g = DVec3::new(0.0, -9.81, 0.0);
        for dt in [1e-4, 1e-3, 5e-3] {
            let starts = sprays(4000, DVec3::new(0.0, 1.0, 0.6), DVec3::new(0.0, 1.0, 0.0), 0.25, 7);
            let results = chords_against_bounds(&index, g, dt, &starts);
            let (mut hits, mut tight, mut misses, mut asleep) = (0, 0, 0, 0);
            for (&(p, v), &(hit, bound)) in starts.iter().zip(&results) {
                match hit {
                    Some(t1) => {
                        hits += 1;
                        assert!(
                            bound <= t1,
                            "dt {dt}: chord ending at {t1} strikes a bar before the bound {bound} (p {p}, v {v})"
                        );
                        // Entering a bar's box comes before striking the bar by at most the time to
                        // cross the box (the layer's slab, twice the diameter deep with both layers).
                        tight += usize::from(t1 - bound <= 2.0 * dt + 0.024 / v.z.abs());
                    }
                    None => {
                        // The layers' own bound (the full one also wakes a particle leaving the box of
                        // all surfaces, to retire it).
                        misses += 1;
                        let motion = FreeFlight::new(p, v, g, FlightAssumption::Parabola { dt_s: dt });
                        let layers = index.bar_layers.iter().map(|l| l.time_to_enter(&motion, f64::INFINITY));
                        asleep += usize::from(layers.fold(f64::INFINITY, f64::min) == f64::INFINITY);
                    }
                }
            }
            // Bars cover about a sixth of the mesh: some hit, most thread through and are never woken.
            assert!(hits > 300 && misses > 2000, "dt {dt}: {hits} hits, {misses} misses");
            assert!(
                tight * 100 >= hits * 95,
                "dt {dt}: {tight} of {hits} hits within two steps and a box crossing of the bound"
            );
            assert!(asleep * 100 >= misses * 85, "dt {dt}: {asleep} of {misses} misses never woken");
        }
    }

    #[test]
    fn a_tilted_grid_is_layered_and_its_bound_holds_with_gravity_across_the_layers() {
        // Rotated 30 degrees about X and 20 about Y: gravity has a part along every layer axis, so every
        // coordinate is quadratic; particles also fly up and fall back through the mesh.
        let pose = Pose { translation: (0.3, 1.0, 0.0), rotation_deg: (30.0, 20.0, 0.0), look_at: None };
        let index = grid_index(pose, (1.2, 1.2), (0.1, 0.12), 0.016);
        assert_eq!(index.bar_layers.len(), 2);
        assert!(index.bar_layers.iter().all(|l| l.slack < 1e-6));
        let g = DVec3::new(0.0, -9.81, 0.0);
        for (seed, from) in [(1, DVec3::new(0.3, 1.2, 1.0)), (2, DVec3::new(0.2, 0.6, -0.6))] {
            let starts = sprays(3000, from, DVec3::new(0.3, 1.6, 0.0), 0.6, seed);
            let results = chords_against_bounds(&index, g, 1e-3, &starts);
            let hits = results.iter().filter(|r| r.0.is_some()).count();
            assert!(hits > 200, "{hits} hits");
            for (&(p, v), &(hit, bound)) in starts.iter().zip(&results) {
                if let Some(t1) = hit {
                    assert!(bound <= t1, "chord ending at {t1} strikes a bar before the bound {bound} (p {p}, v {v})");
                }
            }
        }
    }

    #[test]
    fn the_layers_name_the_bars_whose_boxes_a_segment_overlaps_as_the_tree_does() {
        use rand::{Rng, SeedableRng};
        let square = paper_mesh();
        let tilted = grid_index(
            Pose { translation: (0.3, 1.0, 0.0), rotation_deg: (30.0, 20.0, 0.0), look_at: None },
            (1.2, 1.2),
            (0.1, 0.12),
            0.016,
        );
        // The square mesh with three loose bars across it, each its own way: they stay in the tree.
        let mut mixed = paper_mesh();
        for (k, rotation_deg) in [(0.0, 0.0, 45.0), (30.0, 0.0, 10.0), (90.0, 0.0, 0.0)].into_iter().enumerate() {
            let pose = Pose { translation: (0.1 * k as f64, 1.0, 0.06), rotation_deg, look_at: None };
            let surface = SpraySurface {
                shape: crate::physics::geometry::SurfaceShape::Cylinder {
                    radius_m: 0.01,
                    length_m: 1.0,
                    arc_deg: (0.0, 360.0),
                },
                material: MaterialPreset::WetMix.material(),
                cell_size_m: 0.01,
            };
            let global = GlobalTransform::from(pose.transform());
            mixed.surfaces.push(SurfaceIndex::entry(Entity::from_raw_u32(100 + k as u32).unwrap(), &surface, &global));
        }
        mixed.refresh_broad_phase();
        assert!(!mixed.unlayered_tree.is_empty());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let centres = [DVec3::new(0.0, 1.0, 0.05), DVec3::new(0.3, 1.0, 0.0), DVec3::new(0.0, 1.0, 0.05)];
        for (index, centre) in [&square, &tilted, &mixed].into_iter().zip(centres) {
            assert_eq!(index.bar_layers.len(), 2);
            let (mut named, mut segments) = (0, 0);
            for k in 0..20_000 {
                // Segments of a step or a few around the mesh, some along its plane, some far longer.
                let length = [0.03, 0.3, 3.0][k % 3];
                let p0 = centre
                    + DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-0.1..0.1));
                let d =
                    DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                let seg = Aabb::of_segment(p0, p0 + d * length);
                let mut by_tree = Vec::new();
                index.cylinder_tree.for_each_overlap(&seg, |e| by_tree.push(e.surface));
                let mut by_layers = Vec::new();
                index.for_each_cylinder_overlap(&seg, |e| by_layers.push(e.surface));
                by_tree.sort_unstable();
                by_layers.sort_unstable();
                assert_eq!(by_layers, by_tree, "segment box {seg:?}");
                named += by_tree.len();
                segments += usize::from(!by_tree.is_empty());
            }
            // Most segments near the mesh overlap a bar's box; the long ones overlap many.
            assert!(segments > 5_000 && named > 3 * segments, "{segments} segments named {named} bars");
        }
        // A box of no usable numbers names nothing either way.
        let broken = Aabb { min: DVec3::NAN, max: DVec3::new(0.0, 1.0, 0.05) };
        square.cylinder_tree.for_each_overlap(&broken, |e| panic!("the tree named bar {}", e.surface));
        square.for_each_cylinder_overlap(&broken, |e| panic!("a layer named bar {}", e.surface));
    }

    #[test]
    fn a_grid_settles_both_layers_only_where_neither_could_lower_the_bound() {
        let g = DVec3::new(0.0, -9.81, 0.0);
        // The paper's mesh; the same mesh turned to face the other way (its layers' normals and across
        // axes flipped); one sparse and thick, with a wall bound to undercut.
        let facing = |deg: f64| Pose { translation: (0.2, 1.0, 0.05), rotation_deg: (0.0, deg, 0.0), look_at: None };
        let grids = [
            paper_mesh(),
            grid_index(facing(180.0), (1.8, 1.8), (0.15, 0.15), 0.012),
            grid_index(facing(0.0), (1.2, 1.0), (0.3, 0.25), 0.03),
        ];
        for (n, index) in grids.iter().enumerate() {
            assert_eq!(index.bar_grids.len(), 1, "mesh {n}");
            assert!(index.lone_layers.is_empty(), "mesh {n}");
            let grid = &index.bar_grids[0];
            let (mut settled, mut crossing, mut one) = (0, 0, 0);
            for (p, v) in sprays(6000, DVec3::new(0.1, 1.0, 0.8), DVec3::new(0.1, 1.0, 0.0), 0.5, 5 + n as u64) {
                let motion = FreeFlight::new(p, v, g, FlightAssumption::Parabola { dt_s: 1e-3 });
                // Bounds from elsewhere to undercut: none, the wall behind the mesh, and one before it.
                for best in [f64::INFINITY, (p.z + 0.001) / -v.z, 0.5 * (p.z - 0.1) / -v.z] {
                    let best = if best > 0.0 { best } else { f64::INFINITY };
                    let reach = grid.in_reach(&motion, best);
                    for (bit, &k) in grid.layers.iter().enumerate() {
                        if reach & (1 << bit) == 0 {
                            let layer = &index.bar_layers[k];
                            let bound = layer.time_to_enter_finite(&motion, best);
                            assert_eq!(bound, best, "mesh {n}, layer {k}, p {p}, v {v}");
                        }
                    }
                    if v.z < 0.0 && best == f64::INFINITY {
                        crossing += 1;
                        settled += usize::from(reach == 0);
                        one += usize::from(reach.count_ones() == 1);
                    }
                }
            }
            // Most particles thread the mesh between its bars: the grid settles them; of the others most
            // come near a bar of one layer only, and only that layer is asked.
            assert!(
                one * 2 > crossing - settled,
                "mesh {n}: {one} near one layer of {} not settled",
                crossing - settled
            );
            assert!(settled * 2 > crossing, "mesh {n}: {settled} settled of {crossing} crossing");
        }
        // Gravity along the normal (a mesh lying flat), and a tilted mesh: left to the layers.
        let flat = grid_index(
            Pose { translation: (0.0, 0.5, 0.0), rotation_deg: (90.0, 0.0, 0.0), look_at: None },
            (1.0, 1.0),
            (0.1, 0.1),
            0.012,
        );
        assert_eq!(flat.bar_grids.len(), 1);
        let motion = FreeFlight::new(
            DVec3::new(0.03, 1.0, 0.02),
            DVec3::new(0.0, -5.0, 0.0),
            g,
            FlightAssumption::Parabola { dt_s: 1e-3 },
        );
        assert_eq!(flat.bar_grids[0].in_reach(&motion, f64::INFINITY), 0b11);
        let tilted = grid_index(
            Pose { translation: (0.3, 1.0, 0.0), rotation_deg: (30.0, 20.0, 0.0), look_at: None },
            (1.2, 1.2),
            (0.1, 0.12),
            0.016,
        );
        assert!(tilted.bar_grids.is_empty());
        assert_eq!(tilted.lone_layers, vec![0, 1]);
    }

    #[test]
    fn a_chord_sagging_onto_a_bar_along_oblique_gravity_is_not_skipped() {
        // Gravity tilted 30 degrees off -Y and a grid turned so that its normal lies along gravity: the
        // chord's sag (|g| dt^2 / 8 = 31 um at 5 ms) is all along the layer's normal, more than the
        // largest per-world-axis part of it (27 um). A parabola crossing a bar with its apex 30.2 um outside
        // the bar's wall has the chord of the step centred on the apex cut the bar.
        let g = DVec3::new(0.0, -9.81 * 30f64.to_radians().cos(), -9.81 * 30f64.to_radians().sin());
        let pose = Pose { translation: (0.0, 1.0, 0.0), rotation_deg: (-60.0, 0.0, 0.0), look_at: None };
        let index = grid_index(pose, (0.6, 0.6), (0.3, 0.3), 0.012);
        assert_eq!(index.bar_layers.len(), 2);
        // Rounding of the poses leaves the layers far less slack than the 3.5 um that would hide the sag.
        assert!(
            index.bar_layers.iter().all(|l| l.slack < 1e-6),
            "{:?}",
            index.bar_layers.iter().map(|l| l.slack).collect::<Vec<_>>()
        );
        let dt = 5e-3;
        let normal = -g.normalize();
        let mut checked = 0;
        for s in &index.surfaces {
            let crate::physics::geometry::PlacedShape::Cylinder { frame, radius, .. } = &s.shape else { continue };
            if frame.y.dot(g).abs() > 1e-6 {
                continue;
            }
            // Apex above the bar's axis on the side away from gravity, crossing the bar.
            let t_apex = 7.5 * dt;
            let apex = frame.origin + normal * (radius + 3.02e-5);
            // Fast (20 m/s), so that it is over the bar's box for a fraction of a millisecond; the grid has
            // three bars a layer, so that each is solved exactly over the long stay in the layer's slab.
            let w = normal.cross(frame.y).normalize() * 20.0;
            let p = apex - w * t_apex + g * (0.5 * t_apex * t_apex);
            let v = w - g * t_apex;
            let at = |t: f64| p + v * t + g * (0.5 * t * t);
            let (t0, t1) = (7.0 * dt, 8.0 * dt);
            assert!((at(t_apex) - apex).length() < 1e-12);
            assert!(
                crate::surfaces::contact::earliest_hit(&index, at(t0), at(t1)).is_some(),
                "the chord should cut the bar"
            );
            let bound = index.time_to_reach(p, v, g, dt, None, FlightAssumption::Parabola { dt_s: dt });
            assert!(bound <= t1, "the step ending at {t1} strikes the bar but the bound is {bound}");
            checked += 1;
        }
        assert!(checked >= 3, "{checked} bars checked");
    }

    #[test]
    fn strays_of_several_kinds_in_one_bar_add_up_in_the_slack() {
        // Three bars along X in the plane y = 0, 0.15 m apart along Z; the middle one 0.8 um longer and its
        // centre 50 um along its axis: its end sticks out of the ideal box by both together.
        let bar = |z: f64, half_length: f64, x: f64| {
            let r = 0.006;
            CylinderEntry {
                surface: 0,
                aabb: crate::physics::geometry::Aabb {
                    min: DVec3::new(x - half_length, -r, z - r),
                    max: DVec3::new(x + half_length, r, z + r),
                },
                origin: DVec3::new(x, 0.0, z),
                axis: DVec3::X,
                radius: r,
                half_length,
                solid: false,
            }
        };
        let bars = vec![bar(0.0, 0.8999996, 0.0), bar(0.15, 0.9000004, 5e-5), bar(0.3, 0.8999996, 0.0)];
        let (layers, rest) = BarLayer::group(bars);
        assert_eq!((layers.len(), rest.len()), (1, 0));
        // Straight down onto the middle bar's far end, 0.5 um inside it.
        let end = 5e-5 + 0.9000004;
        let (p, v, g) = (DVec3::new(end - 5e-7, 0.1, 0.15), DVec3::new(0.0, -5.0, 0.0), DVec3::new(0.0, -9.81, 0.0));
        let hit = (0.1f64 - 0.006) / 5.0;
        let motion = FreeFlight::new(p, v, g, FlightAssumption::Parabola { dt_s: 1e-4 });
        let bound = layers[0].time_to_enter(&motion, f64::INFINITY);
        assert!(bound <= hit, "the bar is struck at about {hit} s but the bound is {bound}");
    }
}
