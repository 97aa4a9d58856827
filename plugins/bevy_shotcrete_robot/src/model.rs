//! Robot models from URDF: links, joints and collision geometry, checked into a tree.
//!
//! [`RobotModel::load`] reads a URDF with `urdf-rs` and checks what the parser does not: every joint's
//! parent and child link exists, each link has at most one parent joint, there is exactly one root and no
//! cycle, joint types are ones a serial spraying machine has (revolute, continuous, prismatic, fixed),
//! revolute and prismatic limits are finite with `lower <= upper`, axes are non-zero, and every mesh file
//! exists. Errors name the element (`joint "elbow"`, `link "tool0"`). `package://name/...` and relative mesh
//! paths resolve against the URDF's folder (for `package://`, the folder of the URDF and its parents are
//! searched for a folder called `name`, as a ROS workspace lays them out).
//!
//! Everything here is in the URDF's own Z-up frame; the Y-up turn happens at the robot's root entity.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use bevy::math::{DQuat, DVec3};

use crate::RobotError;

/// A rigid transform (URDF `<origin>`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Isometry {
    pub translation: DVec3,
    pub rotation: DQuat,
}

impl Default for Isometry {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Isometry {
    pub const IDENTITY: Isometry = Isometry { translation: DVec3::ZERO, rotation: DQuat::IDENTITY };

    pub fn new(translation: DVec3, rotation: DQuat) -> Self {
        Self { translation, rotation }
    }

    /// URDF's `xyz` and `rpy`: roll about X, pitch about Y, yaw about Z, all about the fixed parent axes
    /// (so the rotation is `Rz(yaw) Ry(pitch) Rx(roll)`).
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let rotation = DQuat::from_rotation_z(rpy[2]) * DQuat::from_rotation_y(rpy[1]) * DQuat::from_rotation_x(rpy[0]);
        Self { translation: DVec3::from(xyz), rotation }
    }

    /// `self * other`: first `other`, then `self`.
    #[inline]
    pub fn mul(&self, other: &Isometry) -> Isometry {
        Isometry {
            translation: self.translation + self.rotation * other.translation,
            rotation: self.rotation * other.rotation,
        }
    }

    #[inline]
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.translation + self.rotation * p
    }

    pub fn inverse(&self) -> Isometry {
        let r = self.rotation.inverse();
        Isometry { translation: -(r * self.translation), rotation: r }
    }
}

/// Kinds of joint a spraying machine has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis within limits.
    Revolute,
    /// Rotation about the axis without limits.
    Continuous,
    /// Translation along the axis within limits.
    Prismatic,
    Fixed,
}

impl JointKind {
    pub fn is_movable(self) -> bool {
        self != JointKind::Fixed
    }
}

/// One joint.
#[derive(Clone, Debug, PartialEq)]
pub struct JointModel {
    pub name: String,
    pub kind: JointKind,
    /// Index of the parent and child link.
    pub parent: usize,
    pub child: usize,
    /// Child frame in the parent frame at joint position 0.
    pub origin: Isometry,
    /// Unit axis in the joint frame.
    pub axis: DVec3,
    /// Position limits in rad or m (infinite for continuous joints).
    pub lower: f64,
    pub upper: f64,
}

impl JointModel {
    /// The child's frame in the parent's frame at joint position `q`.
    #[inline]
    pub fn transform(&self, q: f64) -> Isometry {
        match self.kind {
            JointKind::Revolute | JointKind::Continuous => {
                self.origin.mul(&Isometry::new(DVec3::ZERO, DQuat::from_axis_angle(self.axis, q)))
            }
            JointKind::Prismatic => self.origin.mul(&Isometry::new(self.axis * q, DQuat::IDENTITY)),
            JointKind::Fixed => self.origin,
        }
    }

    pub fn within_limits(&self, q: f64) -> bool {
        q.is_finite() && q >= self.lower - 1e-12 && q <= self.upper + 1e-12
    }
}

/// Collision geometry of a link, in the link frame (URDF conventions: a cylinder's axis is its local Z).
#[derive(Clone, Debug, PartialEq)]
pub enum CollisionShape {
    Box {
        size: DVec3,
    },
    Cylinder {
        radius: f64,
        length: f64,
    },
    Capsule {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// A triangle mesh, scaled, in the collision frame.
    Mesh {
        vertices: Vec<DVec3>,
        triangles: Vec<[u32; 3]>,
        file: PathBuf,
    },
}

impl CollisionShape {
    /// A box around the shape in its own frame (URDF conventions), as (min, max).
    pub fn local_bounds(&self) -> (DVec3, DVec3) {
        let half = match self {
            CollisionShape::Box { size } => 0.5 * *size,
            CollisionShape::Cylinder { radius, length } => DVec3::new(*radius, *radius, 0.5 * length),
            CollisionShape::Capsule { radius, length } => DVec3::new(*radius, *radius, 0.5 * length + radius),
            CollisionShape::Sphere { radius } => DVec3::splat(*radius),
            CollisionShape::Mesh { vertices, .. } => return vertex_bounds(vertices),
        };
        (-half, half)
    }
}

/// The box around a set of vertices, as (min, max).
pub fn vertex_bounds(vertices: &[DVec3]) -> (DVec3, DVec3) {
    let lo = vertices.iter().copied().fold(DVec3::INFINITY, DVec3::min);
    let hi = vertices.iter().copied().fold(DVec3::NEG_INFINITY, DVec3::max);
    (lo, hi)
}

/// The world box around a local box `(min, max)` placed by `pose`.
pub fn placed_bounds(pose: &Isometry, (min, max): (DVec3, DVec3)) -> (DVec3, DVec3) {
    let centre = pose.transform_point(0.5 * (min + max));
    let half = 0.5 * (max - min);
    let m = bevy::math::DMat3::from_quat(pose.rotation);
    let extent = DVec3::new(m.row(0).abs().dot(half), m.row(1).abs().dot(half), m.row(2).abs().dot(half));
    (centre - extent, centre + extent)
}

/// One collision element.
#[derive(Clone, Debug, PartialEq)]
pub struct Collision {
    pub origin: Isometry,
    pub shape: CollisionShape,
}

/// One link.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkModel {
    pub name: String,
    pub collisions: Vec<Collision>,
    /// The joint whose child this link is (`None` for the root).
    pub parent_joint: Option<usize>,
}

/// A robot: links in a tree, joints between them, in parent-before-child order.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotModel {
    pub name: String,
    pub links: Vec<LinkModel>,
    pub joints: Vec<JointModel>,
    /// Index of the root link.
    pub root: usize,
    /// Joints in an order where every joint's parent link is placed before it.
    pub joint_order: Vec<usize>,
    /// The URDF file (for reports and errors).
    pub source: PathBuf,
}

/// The joint types urdf-rs parses, as written in URDF.
const KNOWN_TYPES: [&str; 7] = ["revolute", "continuous", "prismatic", "fixed", "floating", "planar", "spherical"];

impl RobotModel {
    /// Reads and checks a URDF file; mesh paths resolve against its folder.
    pub fn load(path: &Path) -> Result<RobotModel, RobotError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| RobotError::urdf(path, format!("cannot read the file: {e}")))?;
        Self::parse(&text, path)
    }

    /// Parses and checks URDF text; `path` names it in errors and anchors relative mesh paths.
    pub fn parse(text: &str, path: &Path) -> Result<RobotModel, RobotError> {
        check_joint_types(text, path)?;
        let urdf = urdf_rs::read_from_string(text).map_err(|e| RobotError::urdf(path, format!("{e}")))?;
        let folder = path.parent().unwrap_or(Path::new("."));
        let mut index = HashMap::new();
        let mut links = Vec::new();
        for l in &urdf.links {
            if index.insert(l.name.clone(), links.len()).is_some() {
                return Err(RobotError::urdf(path, format!("link \"{}\" is defined twice", l.name)));
            }
            let mut collisions = Vec::new();
            for c in &l.collision {
                let shape = collision_shape(&c.geometry, folder, path, &l.name)?;
                collisions.push(Collision { origin: Isometry::from_xyz_rpy(c.origin.xyz.0, c.origin.rpy.0), shape });
            }
            links.push(LinkModel { name: l.name.clone(), collisions, parent_joint: None });
        }
        if links.is_empty() {
            return Err(RobotError::urdf(path, "the robot has no links".into()));
        }
        let mut joints = Vec::new();
        let mut joint_names = BTreeMap::new();
        for j in &urdf.joints {
            let name = &j.name;
            if joint_names.insert(name.clone(), ()).is_some() {
                return Err(RobotError::urdf(path, format!("joint \"{name}\" is defined twice")));
            }
            let find = |role: &str, link: &str| {
                index.get(link).copied().ok_or_else(|| {
                    RobotError::urdf(path, format!("joint \"{name}\": {role} link \"{link}\" is not defined"))
                })
            };
            let parent = find("parent", &j.parent.link)?;
            let child = find("child", &j.child.link)?;
            if parent == child {
                return Err(RobotError::urdf(
                    path,
                    format!("joint \"{name}\" joins link \"{}\" to itself", j.parent.link),
                ));
            }
            if let Some(other) = links[child].parent_joint {
                let other: &JointModel = &joints[other];
                return Err(RobotError::urdf(
                    path,
                    format!("link \"{}\" is the child of two joints, \"{}\" and \"{name}\"", j.child.link, other.name),
                ));
            }
            let kind = match &j.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                other => {
                    return Err(RobotError::urdf(
                        path,
                        format!(
                            "joint \"{name}\": type {other:?} is not supported (revolute, continuous, prismatic, fixed)"
                        ),
                    ));
                }
            };
            let axis = DVec3::from(j.axis.xyz.0);
            if kind.is_movable() && !(axis.is_finite() && axis.length() > 1e-9) {
                return Err(RobotError::urdf(
                    path,
                    format!("joint \"{name}\": axis {:?} is not a direction", j.axis.xyz.0),
                ));
            }
            let (lower, upper) = match kind {
                JointKind::Revolute | JointKind::Prismatic => {
                    let (lo, hi) = (j.limit.lower, j.limit.upper);
                    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                        return Err(RobotError::urdf(
                            path,
                            format!(
                                "joint \"{name}\": limits lower = {lo}, upper = {hi} must be finite with lower <= upper"
                            ),
                        ));
                    }
                    (lo, hi)
                }
                JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
                JointKind::Fixed => (0.0, 0.0),
            };
            let origin = Isometry::from_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0);
            if !(origin.translation.is_finite() && origin.rotation.is_finite()) {
                return Err(RobotError::urdf(path, format!("joint \"{name}\": origin is not finite")));
            }
            links[child].parent_joint = Some(joints.len());
            joints.push(JointModel {
                name: name.clone(),
                kind,
                parent,
                child,
                origin,
                axis: if kind.is_movable() { axis.normalize() } else { DVec3::Z },
                lower,
                upper,
            });
        }
        let roots: Vec<usize> = (0..links.len()).filter(|&k| links[k].parent_joint.is_none()).collect();
        // With one parent joint per link, n links and n - 1 joints form a tree exactly when one link has
        // no parent; a cycle leaves no root at all (or a second root beside the cycle).
        let root = match roots.as_slice() {
            [r] => *r,
            [] => return Err(RobotError::urdf(path, "the joints form a cycle: every link has a parent joint".into())),
            many => {
                let names: Vec<_> = many.iter().map(|&k| format!("\"{}\"", links[k].name)).collect();
                return Err(RobotError::urdf(
                    path,
                    format!("links {} have no parent joint: a robot has one root link", names.join(", ")),
                ));
            }
        };
        // Order joints from the root outward; a link not reached is on a cycle.
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
        for (k, j) in joints.iter().enumerate() {
            children[j.parent].push(k);
        }
        let mut joint_order = Vec::new();
        let mut stack = vec![root];
        let mut reached = vec![false; links.len()];
        while let Some(l) = stack.pop() {
            reached[l] = true;
            for &j in &children[l] {
                joint_order.push(j);
                stack.push(joints[j].child);
            }
        }
        if let Some(k) = reached.iter().position(|r| !r) {
            return Err(RobotError::urdf(
                path,
                format!("link \"{}\" is on a cycle of joints (not reachable from the root)", links[k].name),
            ));
        }
        Ok(RobotModel { name: urdf.name.clone(), links, joints, root, joint_order, source: path.to_owned() })
    }

    pub fn link(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Names of the links, for error messages.
    pub fn link_names(&self) -> String {
        self.links.iter().map(|l| format!("\"{}\"", l.name)).collect::<Vec<_>>().join(", ")
    }

    pub fn joint_names(&self) -> String {
        self.joints
            .iter()
            .filter(|j| j.kind.is_movable())
            .map(|j| format!("\"{}\"", j.name))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The joints from the root to `link`, root first.
    pub fn chain_to(&self, link: usize) -> Vec<usize> {
        let mut chain = Vec::new();
        let mut l = link;
        while let Some(j) = self.links[l].parent_joint {
            chain.push(j);
            l = self.joints[j].parent;
        }
        chain.reverse();
        chain
    }
}

/// Finds `type="..."` of every `<joint>` element and rejects the unknown ones by name before the parser,
/// whose message for them does not say which joint it was.
fn check_joint_types(text: &str, path: &Path) -> Result<(), RobotError> {
    let mut rest = text;
    while let Some(at) = rest.find("<joint") {
        rest = &rest[at + 6..];
        // `<joint_limits ...>` and the like are other elements.
        if !rest.starts_with(|c: char| c.is_whitespace()) {
            continue;
        }
        let end = rest.find('>').unwrap_or(rest.len());
        let tag = &rest[..end];
        let attribute = |key: &str| {
            let mut search = tag;
            while let Some(k) = search.find(key) {
                let before_ok = k == 0 || search[..k].ends_with(|c: char| c.is_whitespace());
                let after = search[k + key.len()..].trim_start();
                if before_ok && let Some(value) = after.strip_prefix('=') {
                    let value = value.trim_start();
                    let quote = value.chars().next()?;
                    if quote == '"' || quote == '\'' {
                        let inner = &value[1..];
                        return inner.find(quote).map(|e| inner[..e].to_owned());
                    }
                }
                search = &search[k + key.len()..];
            }
            None
        };
        let name = attribute("name").unwrap_or_else(|| "?".into());
        match attribute("type") {
            Some(t) if KNOWN_TYPES.contains(&t.as_str()) => {}
            Some(t) => {
                return Err(RobotError::urdf(
                    path,
                    format!("joint \"{name}\": unknown type \"{t}\" (revolute, continuous, prismatic or fixed)"),
                ));
            }
            None => return Err(RobotError::urdf(path, format!("joint \"{name}\" has no type"))),
        }
    }
    Ok(())
}

/// Resolves a mesh file name against the URDF's folder.
pub fn resolve_mesh(filename: &str, folder: &Path) -> Option<PathBuf> {
    if let Some(rest) = filename.strip_prefix("package://") {
        let (package, inner) = rest.split_once('/')?;
        // The URDF's folder and its parents, each as the package itself or as a folder that holds it.
        for dir in folder.ancestors() {
            if dir.file_name().is_some_and(|n| n == package) {
                let p = dir.join(inner);
                if p.exists() {
                    return Some(p);
                }
            }
            let p = dir.join(package).join(inner);
            if p.exists() {
                return Some(p);
            }
        }
        return None;
    }
    let plain = filename.strip_prefix("file://").unwrap_or(filename);
    let p = Path::new(plain);
    let p = if p.is_absolute() { p.to_owned() } else { folder.join(p) };
    p.exists().then_some(p)
}

fn collision_shape(
    geometry: &urdf_rs::Geometry,
    folder: &Path,
    path: &Path,
    link: &str,
) -> Result<CollisionShape, RobotError> {
    let positive = |what: &str, x: f64| {
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(RobotError::urdf(path, format!("link \"{link}\": collision {what} = {x} must be > 0 m")))
        }
    };
    Ok(match geometry {
        urdf_rs::Geometry::Box { size } => CollisionShape::Box {
            size: DVec3::new(
                positive("box size x", size[0])?,
                positive("box size y", size[1])?,
                positive("box size z", size[2])?,
            ),
        },
        urdf_rs::Geometry::Cylinder { radius, length } => CollisionShape::Cylinder {
            radius: positive("cylinder radius", *radius)?,
            length: positive("cylinder length", *length)?,
        },
        urdf_rs::Geometry::Capsule { radius, length } => CollisionShape::Capsule {
            radius: positive("capsule radius", *radius)?,
            length: positive("capsule length", *length)?,
        },
        urdf_rs::Geometry::Sphere { radius } => CollisionShape::Sphere { radius: positive("sphere radius", *radius)? },
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let file = resolve_mesh(filename, folder).ok_or_else(|| {
                RobotError::urdf(
                    path,
                    format!("link \"{link}\": mesh file \"{filename}\" not found (relative to {})", folder.display()),
                )
            })?;
            let scale = scale.as_ref().map_or(DVec3::ONE, |s| DVec3::from(s.0));
            let (vertices, triangles) = crate::stl::read_stl(&file)
                .map_err(|e| RobotError::urdf(path, format!("link \"{link}\": mesh \"{}\": {e}", file.display())))?;
            CollisionShape::Mesh { vertices: vertices.into_iter().map(|v| v * scale).collect(), triangles, file }
        }
    })
}
