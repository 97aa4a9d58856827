//! A bounding-volume hierarchy over the cylinder surfaces (bars, pipes, linings), so that a rebar mesh of
//! hundreds of bars costs a particle a few box tests rather than one test per bar.
//!
//! Two queries: which cylinders' boxes a segment's box overlaps (for the exact test), and a lower bound on
//! the distance from a point to the nearest cylinder wall (for the time-to-contact bound that lets a
//! particle skip collision tests, [`crate::surface::SurfaceIndex::time_to_reach`]).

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
    /// Builds the tree by median splits along the longest axis of the entries' centres.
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
        if end - start <= LEAF_SIZE {
            nodes.push(Node::Leaf { aabb, start: start as u32, count: (end - start) as u32 });
            return id;
        }
        let centre = |e: &CylinderEntry| (e.aabb.min + e.aabb.max) * 0.5;
        let spread = union(entries[start..end].iter().map(|e| Aabb { min: centre(e), max: centre(e) }));
        let ext = spread.max - spread.min;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        // Sort by centre, ties by surface index: the tree depends only on the surfaces.
        entries[start..end].sort_by(|a, b| centre(a)[axis].total_cmp(&centre(b)[axis]).then(a.surface.cmp(&b.surface)));
        let mid = start + (end - start) / 2;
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

    /// Lower bounds on the distance from `p` to the nearest cylinder wall: `(outside, inside)`, the nearest
    /// among cylinders whose solid `p` is outside of, and among those it is inside of (infinite when there
    /// are none). For each cylinder the bound is the larger of the distance to its box and the distance to
    /// its infinite wall. The search stops as soon as an outside bound at or below `enough` is found (the
    /// caller has no use for a smaller one); with `enough = 0` the result is the exact minimum.
    pub fn nearest_walls(&self, p: DVec3, enough: f64) -> (f64, f64) {
        let (mut outside, mut inside) = (f64::INFINITY, f64::INFINITY);
        if self.nodes.is_empty() {
            return (outside, inside);
        }
        let box_distance_sq = |b: &Aabb| (b.min - p).max(p - b.max).max(DVec3::ZERO).length_squared();
        let mut stack = [(0u32, 0.0f64); 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let (id, d2) = stack[top];
            // A box farther than the nearest outside wall found cannot hold a nearer one, nor (d > 0)
            // a cylinder `p` is inside of.
            if d2 > 0.0 && d2 >= outside * outside {
                continue;
            }
            match self.nodes[id as usize] {
                Node::Leaf { start, count, .. } => {
                    for e in &self.entries[start as usize..(start + count) as usize] {
                        let r = p - e.origin;
                        let a = r.dot(e.axis);
                        let w = (r - e.axis * a).length();
                        if w < e.radius && a.abs() < e.half_length {
                            inside = inside.min(e.radius - w);
                        } else {
                            let d = box_distance_sq(&e.aabb).sqrt().max((w - e.radius).abs());
                            outside = outside.min(d);
                        }
                    }
                    if outside <= enough {
                        return (outside, inside);
                    }
                }
                Node::Inner { left, right, .. } => {
                    let (dl, dr) = (
                        box_distance_sq(self.nodes[left as usize].aabb()),
                        box_distance_sq(self.nodes[right as usize].aabb()),
                    );
                    // Nearer child on top of the stack: visited first, it shrinks `outside` sooner.
                    let (near, far) = if dl <= dr { ((left, dl), (right, dr)) } else { ((right, dr), (left, dl)) };
                    stack[top] = far;
                    stack[top + 1] = near;
                    top += 2;
                }
            }
        }
        (outside, inside)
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

    fn brute(entries: &[CylinderEntry], p: DVec3) -> (f64, f64) {
        let tree = CylinderTree {
            entries: entries.to_vec(),
            nodes: vec![Node::Leaf {
                aabb: union(entries.iter().map(|e| e.aabb)),
                start: 0,
                count: entries.len() as u32,
            }],
        };
        tree.nearest_walls(p, 0.0)
    }

    #[test]
    fn overlaps_and_nearest_walls_match_a_linear_scan() {
        let entries: Vec<_> = (0..200).map(|k| bar(k, k as f64 * 0.15)).collect();
        let tree = CylinderTree::new(entries.clone());
        for k in 0..500 {
            let p = DVec3::new(k as f64 * 0.061 - 1.0, (k % 7) as f64 * 0.4 - 1.2, (k % 5) as f64 * 0.02 - 0.04);
            assert_eq!(tree.nearest_walls(p, 0.0), brute(&entries, p), "at {p}");
            // Stopping early never reports a bound above the exact one, nor one below what was asked for.
            let (exact, _) = tree.nearest_walls(p, 0.0);
            let (early, _) = tree.nearest_walls(p, 0.05);
            assert!(early >= exact && (early <= 0.05 || early == exact));
            let seg = Aabb::of_segment(p, p + DVec3::new(0.2, 0.0, 0.05));
            let mut found: Vec<u32> = Vec::new();
            tree.for_each_overlap(&seg, |e| found.push(e.surface));
            found.sort();
            let expected: Vec<u32> = entries.iter().filter(|e| e.aabb.overlaps(&seg)).map(|e| e.surface).collect();
            assert_eq!(found, expected);
        }
    }
}
