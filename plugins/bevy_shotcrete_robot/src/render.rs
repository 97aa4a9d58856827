//! Robots and obstacles drawn from their collision geometry (feature `render`): every collider this crate
//! spawned gets a mesh of its shape, links in steel grey, scene obstacles a little lighter.

use bevy::app::{App, Plugin, Update};
use bevy::asset::{Assets, RenderAssetUsages};
use bevy::color::Color;
use bevy::ecs::prelude::*;
use bevy::math::{Quat, Vec3};
use bevy::mesh::{Indices, Mesh, Mesh3d, PrimitiveTopology};
use bevy::pbr::{MeshMaterial3d, StandardMaterial};
use bevy::prelude::{Capsule3d, ChildOf, Cuboid, Cylinder, Sphere, Transform};

use crate::drive::{RobotLink, SprayObstacle};
use crate::spawn::ColliderGeometry;

/// The mesh of a collider's shape in its entity's frame.
pub fn geometry_mesh(g: &ColliderGeometry) -> Mesh {
    match g {
        ColliderGeometry::Box { half } => Mesh::from(Cuboid::new(2.0 * half.x, 2.0 * half.y, 2.0 * half.z)),
        ColliderGeometry::Cylinder { radius, half_height } => Mesh::from(Cylinder::new(*radius, 2.0 * half_height)),
        // Bevy's capsule runs along Y: turned onto Z.
        ColliderGeometry::Capsule { radius, half_height } => Mesh::from(Capsule3d::new(*radius, 2.0 * half_height))
            .rotated_by(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)),
        ColliderGeometry::Sphere { radius } => Mesh::from(Sphere::new(*radius)),
        ColliderGeometry::Mesh { vertices, triangles } => {
            let positions: Vec<[f32; 3]> = vertices.iter().map(|v| v.to_array()).collect();
            let mut mesh = Mesh::new(PrimitiveTopology::TriangleList, RenderAssetUsages::default())
                .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, positions)
                .with_inserted_indices(Indices::U32(triangles.iter().flatten().copied().collect()));
            mesh.duplicate_vertices();
            mesh.compute_flat_normals();
            mesh
        }
    }
}

#[derive(Resource)]
struct RigMaterials {
    link: bevy::asset::Handle<StandardMaterial>,
    obstacle: bevy::asset::Handle<StandardMaterial>,
}

fn draw_colliders(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    palette: Option<Res<RigMaterials>>,
    added: Query<(Entity, &ColliderGeometry, Option<&ChildOf>), Added<ColliderGeometry>>,
    links: Query<(), With<RobotLink>>,
    obstacles: Query<(), With<SprayObstacle>>,
) {
    if added.is_empty() {
        return;
    }
    let (link, obstacle) = match palette {
        Some(p) => (p.link.clone(), p.obstacle.clone()),
        None => {
            let link = materials.add(StandardMaterial {
                base_color: Color::srgb(0.95, 0.55, 0.1),
                perceptual_roughness: 0.6,
                metallic: 0.2,
                ..Default::default()
            });
            let obstacle =
                materials.add(StandardMaterial { base_color: Color::srgb(0.6, 0.6, 0.62), ..Default::default() });
            commands.insert_resource(RigMaterials { link: link.clone(), obstacle: obstacle.clone() });
            (link, obstacle)
        }
    };
    for (entity, geometry, parent) in &added {
        let on_link = parent.is_some_and(|p| links.contains(p.parent()));
        if !on_link && !obstacles.contains(entity) {
            continue;
        }
        let material = if on_link { link.clone() } else { obstacle.clone() };
        // A child of the collider, so the collider keeps its own components (and Rapier its own shape).
        commands.spawn((
            Mesh3d(meshes.add(geometry_mesh(geometry))),
            MeshMaterial3d(material),
            Transform::from_translation(Vec3::ZERO),
            ChildOf(entity),
        ));
    }
}

/// Draws robots and obstacles.
pub struct RigRenderPlugin;

impl Plugin for RigRenderPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(Update, draw_colliders);
    }
}
