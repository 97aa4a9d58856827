//! Robot models from URDF: links, joints and collision geometry, checked into a tree.
//!
//! [`RobotModel::load`] reads a URDF as robot makers publish it: `<transmission>`, `<gazebo>` and
//! `<ros2_control>` blocks, comments, `<safety_controller>`, `<calibration>` and `<dynamics>` are read past,
//! `<mimic>` joints follow their joint (`multiplier * q + offset`). The file is first walked as an XML tree
//! (the `<robot>` element's own `<link>`s and `<joint>`s, nothing inside other blocks) so that what is
//! missing is named with its joint or link and line; then `urdf-rs` parses it, and what the parser does
//! not check is checked here: every joint's parent and child link exists, each link has at most one
//! parent joint, there is exactly one root and no cycle, joint types are ones a serial spraying machine
//! has (revolute, continuous, prismatic, fixed), revolute and prismatic limits are finite with
//! `lower <= upper`, axes are non-zero, mimicked joints exist and move, and every mesh file exists and
//! reads. Errors name the file and the element (`joint "elbow"`, `link "tool0"`). A xacro file is refused
//! with the advice to expand it. `package://name/...` and relative mesh paths resolve against the URDF's
//! folder (for `package://`, the folder of the URDF and its parents are searched for a folder called
//! `name`, as a ROS workspace lays them out).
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
    /// A joint that follows another (URDF `<mimic>`): not driven on its own.
    pub mimic: Option<Mimic>,
}

/// `position = multiplier * position of joint + offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mimic {
    /// Index of the followed joint.
    pub joint: usize,
    pub multiplier: f64,
    pub offset: f64,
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

    /// Moves on its own: movable and not a mimic.
    pub fn is_actuated(&self) -> bool {
        self.kind.is_movable() && self.mimic.is_none()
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
    /// The element's `name`, if it has one.
    pub name: Option<String>,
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

/// The URDF version from which `<limit>` attributes may be left out (they then mean no limit).
const OPTIONAL_LIMITS_SINCE: (u32, u32) = (1, 2);

impl RobotModel {
    /// Reads and checks a URDF file; mesh paths resolve against its folder.
    pub fn load(path: &Path) -> Result<RobotModel, RobotError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| RobotError::urdf(path, format!("cannot read the file: {e}")))?;
        Self::parse(&text, path)
    }

    /// Parses and checks URDF text; `path` names it in errors and anchors relative mesh paths.
    pub fn parse(text: &str, path: &Path) -> Result<RobotModel, RobotError> {
        check_structure(text, path)?;
        let urdf = urdf_rs::read_from_string(text).map_err(|e| locate_parse_error(text, path, e))?;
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
                collisions.push(Collision {
                    name: c.name.clone(),
                    origin: Isometry::from_xyz_rpy(c.origin.xyz.0, c.origin.rpy.0),
                    shape,
                });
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
                mimic: None,
            });
        }
        resolve_mimics(&urdf, &mut joints, path)?;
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

    /// Names of the joints that move on their own (movable, not mimics), for error messages.
    pub fn joint_names(&self) -> String {
        self.joints.iter().filter(|j| j.is_actuated()).map(|j| format!("\"{}\"", j.name)).collect::<Vec<_>>().join(", ")
    }

    /// Sets every mimic joint from the joint it follows.
    pub fn apply_mimics(&self, q: &mut [f64]) {
        for (k, j) in self.joints.iter().enumerate() {
            if let Some(m) = j.mimic {
                q[k] = m.multiplier * q[m.joint] + m.offset;
            }
        }
    }

    /// The first mimic joint that `q` puts outside its own limits, as a message naming it.
    pub fn mimic_outside_limits(&self, q: &[f64]) -> Option<String> {
        self.joints.iter().enumerate().find_map(|(k, j)| {
            let m = j.mimic?;
            (!j.within_limits(q[k])).then(|| {
                format!(
                    "joint \"{}\" follows \"{}\" (<mimic>) to {}, outside its limits [{}, {}]",
                    j.name, self.joints[m.joint].name, q[k], j.lower, j.upper
                )
            })
        })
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

/// Walks the file as an XML tree before the parser so that what is missing is named with its element and
/// line (the parser's own messages do not say which joint they were about): a xacro file, a root other than
/// `<robot>`, links and joints without a name, joints without a type, parent or child, a moving joint
/// without `<limit>` or a `<limit>` without `velocity`, a `<mimic>` without its joint. Only the
/// `<robot>` element's own children are looked at: the `<joint>`s inside `<transmission>` or
/// `<ros2_control>` blocks and anything in comments are other things.
fn check_structure(text: &str, path: &Path) -> Result<(), RobotError> {
    let xacro = || {
        RobotError::urdf(
            path,
            "is a xacro file, not a URDF: expand it first (`xacro FILE.urdf.xacro > FILE.urdf`, ROS's xacro \
             package, with the arguments the robot's launch files pass) and give the .urdf"
                .into(),
        )
    };
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("xacro")) {
        return Err(xacro());
    }
    let options = roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() };
    let doc = roxmltree::Document::parse_with_options(text, options).map_err(|e| {
        if text.contains("<xacro:") { xacro() } else { RobotError::urdf(path, format!("is not well-formed XML: {e}")) }
    })?;
    // Generated URDFs often keep the xacro namespace declaration; unexpanded ones still hold its
    // elements (macros, includes, properties) or `${...}` / `$(arg ...)` substitutions.
    let unexpanded = doc.descendants().any(|n| {
        n.tag_name().namespace().is_some_and(|ns| ns.contains("xacro"))
            || n.attributes().any(|a| a.value().contains("${") || a.value().contains("$("))
    });
    if unexpanded {
        return Err(xacro());
    }
    let line = |n: roxmltree::Node| doc.text_pos_at(n.range().start).row;
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(RobotError::urdf(
            path,
            format!("the root element is <{}> (line {}): a URDF's is <robot>", root.tag_name().name(), line(root)),
        ));
    }
    let version = root
        .attribute("version")
        .and_then(|v| v.trim().split_once('.'))
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .unwrap_or((1, 0));
    for link in root.children().filter(|c| c.has_tag_name("link")) {
        if link.attribute("name").is_none_or(|n| n.trim().is_empty()) {
            return Err(RobotError::urdf(path, format!("the <link> at line {} has no name", line(link))));
        }
    }
    for joint in root.children().filter(|c| c.has_tag_name("joint")) {
        let at = line(joint);
        let Some(name) = joint.attribute("name").filter(|n| !n.trim().is_empty()) else {
            return Err(RobotError::urdf(path, format!("the <joint> at line {at} has no name")));
        };
        let kind = match joint.attribute("type") {
            Some(t) if KNOWN_TYPES.contains(&t) => t,
            Some(t) => {
                return Err(RobotError::urdf(
                    path,
                    format!(
                        "joint \"{name}\" (line {at}): unknown type \"{t}\" (revolute, continuous, prismatic or fixed)"
                    ),
                ));
            }
            None => return Err(RobotError::urdf(path, format!("joint \"{name}\" (line {at}) has no type"))),
        };
        for role in ["parent", "child"] {
            if child_element(joint, role).and_then(|e| e.attribute("link")).is_none() {
                return Err(RobotError::urdf(
                    path,
                    format!("joint \"{name}\" (line {at}) has no <{role} link=\"...\"/>"),
                ));
            }
        }
        let limit = child_element(joint, "limit");
        if matches!(kind, "revolute" | "prismatic") && limit.is_none() {
            return Err(RobotError::urdf(
                path,
                format!(
                    "joint \"{name}\" (line {at}): a {kind} joint needs a <limit> (lower, upper, effort, velocity)"
                ),
            ));
        }
        if let Some(limit) = limit
            && version < OPTIONAL_LIMITS_SINCE
            && limit.attribute("velocity").is_none()
        {
            return Err(RobotError::urdf(
                path,
                format!(
                    "joint \"{name}\": the <limit> at line {} has no velocity (URDF before 1.2 requires it on every limit)",
                    line(limit)
                ),
            ));
        }
        if let Some(mimic) = child_element(joint, "mimic")
            && mimic.attribute("joint").is_none()
        {
            return Err(RobotError::urdf(
                path,
                format!("joint \"{name}\": the <mimic> at line {} does not say which joint it follows", line(mimic)),
            ));
        }
    }
    Ok(())
}

/// Names the element urdf-rs refused: each of the robot's own links and joints is parsed alone, and the
/// first that fails is named with its line and the parser's message.
fn locate_parse_error(text: &str, path: &Path, error: urdf_rs::UrdfError) -> RobotError {
    let options = roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() };
    if let Ok(doc) = roxmltree::Document::parse_with_options(text, options) {
        // The probe keeps the root's version (limits differ by version) and its namespace declarations.
        let root = doc.root_element();
        let mut attributes = String::new();
        for ns in root.namespaces().filter_map(|ns| ns.name().map(|name| (name, ns.uri()))) {
            attributes.push_str(&format!(" xmlns:{}=\"{}\"", ns.0, ns.1));
        }
        if let Some(v) = root.attribute("version") {
            attributes.push_str(&format!(" version=\"{v}\""));
        }
        let whole = error.to_string();
        for n in root.children().filter(|c| c.has_tag_name("link") || c.has_tag_name("joint")) {
            let alone = format!("<robot name=\"probe\"{attributes}>{}</robot>", &text[n.range()]);
            // Blamed only when it fails alone as the whole file failed.
            if let Err(e) = urdf_rs::read_from_string(&alone)
                && e.to_string() == whole
            {
                return RobotError::urdf(
                    path,
                    format!(
                        "{} \"{}\" (line {}): the URDF parser (urdf-rs) refused it: {e}",
                        n.tag_name().name(),
                        n.attribute("name").unwrap_or("?"),
                        doc.text_pos_at(n.range().start).row
                    ),
                );
            }
        }
    }
    RobotError::urdf(path, format!("the URDF parser (urdf-rs) refused it: {error}"))
}

/// The first child element of `n` called `name`.
fn child_element<'a, 'input>(n: roxmltree::Node<'a, 'input>, name: &str) -> Option<roxmltree::Node<'a, 'input>> {
    n.children().find(|c| c.has_tag_name(name))
}

/// Links each `<mimic>` joint to the joint it follows: that joint must exist, move, and not be a mimic
/// itself (chains are not followed).
fn resolve_mimics(urdf: &urdf_rs::Robot, joints: &mut [JointModel], path: &Path) -> Result<(), RobotError> {
    for j in &urdf.joints {
        let Some(m) = &j.mimic else { continue };
        let name = &j.name;
        let k = joints.iter().position(|x| &x.name == name).expect("every parsed joint is in the model");
        if !joints[k].kind.is_movable() {
            continue;
        }
        let Some(master) = joints.iter().position(|x| x.name == m.joint) else {
            return Err(RobotError::urdf(
                path,
                format!("joint \"{name}\": <mimic joint=\"{}\"> names no joint of the robot", m.joint),
            ));
        };
        let followed = &urdf.joints.iter().find(|x| x.name == m.joint).expect("found above");
        if master == k || !joints[master].kind.is_movable() || followed.mimic.is_some() {
            return Err(RobotError::urdf(
                path,
                format!(
                    "joint \"{name}\": <mimic joint=\"{}\"> must name another moving joint that is not a mimic itself",
                    m.joint
                ),
            ));
        }
        let (multiplier, offset) = (m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0));
        if !(multiplier.is_finite() && offset.is_finite()) {
            return Err(RobotError::urdf(
                path,
                format!("joint \"{name}\": <mimic> multiplier and offset must be finite"),
            ));
        }
        joints[k].mimic = Some(Mimic { joint: master, multiplier, offset });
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
            if !(scale.is_finite() && scale.abs().cmpgt(DVec3::ZERO).all()) {
                return Err(RobotError::urdf(
                    path,
                    format!(
                        "link \"{link}\": mesh \"{filename}\": scale {:?} must be finite and non-zero on every axis",
                        scale.to_array()
                    ),
                ));
            }
            let mesh = crate::mesh::read_mesh(&file)
                .map_err(|e| RobotError::urdf(path, format!("link \"{link}\": mesh \"{}\": {e}", file.display())))?
                .scaled(scale);
            CollisionShape::Mesh { vertices: mesh.vertices, triangles: mesh.triangles, file }
        }
    })
}
