//! Visualisation (feature `render`): every surface drawn with its live heat map, and the airborne
//! particles as instanced markers.
//!
//! Add [`ShotcreteRenderPlugin`] to an app with Bevy's rendering (`DefaultPlugins`). For each
//! [`SpraySurface`] it spawns a child mesh of the surface's shape (a rectangle, or the cylinder's arc,
//! both sides drawn) textured with the heat map: the colour map and scale of the exported PNGs
//! ([`crate::export::colour`], 0 to the surface's own thickest cell), refreshed at most
//! [`RenderSettings::heat_map_hz`] times a second when the heightfield has changed. [`HeatMapScale`] holds
//! each surface's current scale for a legend. Particles are drawn as small cubes sharing one mesh and
//! material (so the renderer instances them), at most [`RenderSettings::max_particles_shown`] of them,
//! spread evenly over the pool; the simulation keeps all of them.

use bevy::app::{App, Plugin, PostUpdate, Update};
use bevy::asset::{Assets, Handle, RenderAssetUsages};
use bevy::camera::visibility::Visibility;
use bevy::color::{Color, LinearRgba};
use bevy::ecs::prelude::*;
use bevy::image::Image;
use bevy::math::{DVec2, Vec3};
use bevy::mesh::{Indices, Mesh, Mesh3d, PrimitiveTopology};
use bevy::pbr::{MeshMaterial3d, StandardMaterial};
use bevy::prelude::{ChildOf, Cuboid, Name, Rectangle};
use bevy::render::render_resource::{Extent3d, Face, TextureDimension, TextureFormat};
use bevy::time::{Real, Time};
use bevy::transform::components::Transform;

use crate::particles::ParticlePool;
use crate::physics::ballistics::Gravity;
use crate::physics::geometry::SurfaceShape;
use crate::physics::heightfield::Heightfield;
use crate::schedule::SimulationClock;
use crate::surfaces::surface::SpraySurface;

/// What the view shows.
#[derive(Resource, Clone, Debug, PartialEq)]
pub struct RenderSettings {
    /// The most particles drawn (the simulation keeps all).
    pub max_particles_shown: usize,
    /// Side of a particle's marker cube, metres.
    pub particle_size_m: f32,
    /// Heat maps are redrawn at most this often (real time).
    pub heat_map_hz: f64,
    pub show_particles: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { max_particles_shown: 4000, particle_size_m: 0.012, heat_map_hz: 10.0, show_particles: true }
    }
}

/// Each drawn surface's heat-map scale: the thickness shown at the top of the colour map, metres.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct HeatMapScale {
    /// (surface name, thickest cell) in surface entity order.
    pub surfaces: Vec<(String, f64)>,
}

/// The heat-map mesh of a surface (on the child entity that draws it).
#[derive(Component, Clone, Debug)]
pub struct HeatMapView {
    pub surface: Entity,
    pub image: Handle<Image>,
    pub material: Handle<StandardMaterial>,
    /// The heightfield changed since the image was last drawn.
    pub stale: bool,
}

/// Marks a surface whose view has been made.
#[derive(Component, Clone, Copy, Debug)]
pub struct HasHeatMapView(pub Entity);

/// One marker of the particle view.
#[derive(Component, Clone, Copy, Debug)]
pub struct ParticleMarker;

#[derive(Resource, Default)]
struct ParticleAssets {
    mesh: Handle<Mesh>,
    material: Handle<StandardMaterial>,
    markers: Vec<Entity>,
}

#[derive(Resource, Default)]
struct HeatMapClock {
    last_s: f64,
}

/// The heat map of a heightfield as RGBA8 pixels, row 0 at the top (highest v), scaled to `max`.
pub fn heat_map_pixels(hf: &Heightfield, max: f64) -> Vec<u8> {
    if hf.nu == 0 || hf.nv == 0 {
        // Not sized yet (before the first step): one pixel of the empty colour.
        let [r, g, b] = crate::export::colour(0.0);
        return vec![r, g, b, 255];
    }
    let mut data = Vec::with_capacity(hf.nu * hf.nv * 4);
    for row in 0..hf.nv {
        let j = hf.nv - 1 - row;
        for i in 0..hf.nu {
            let t = hf.thickness[j * hf.nu + i];
            let [r, g, b] = crate::export::colour(if max > 0.0 { t / max } else { 0.0 });
            data.extend_from_slice(&[r, g, b, 255]);
        }
    }
    data
}

/// The mesh of a surface's shape in its local frame, with texture coordinates matching
/// [`heat_map_pixels`] (u to the right, v up).
pub fn surface_mesh(shape: &SurfaceShape) -> Mesh {
    match *shape {
        SurfaceShape::Rectangle { size_m } => {
            // Bevy's rectangle lies in XY facing +Z with (0, 0) at the top-left: u right, v up.
            Mesh::from(Rectangle::new(size_m.0 as f32, size_m.1 as f32))
        }
        SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
            let span = (arc_deg.1 - arc_deg.0).to_radians();
            let segments = ((span / 0.05).ceil() as usize).clamp(8, 512);
            let rings = 2;
            let placed = crate::physics::geometry::PlacedShape::new(
                shape,
                crate::physics::geometry::Frame::new(bevy::math::DVec3::ZERO, bevy::math::DQuat::IDENTITY),
            );
            let (mut positions, mut normals, mut uvs) = (Vec::new(), Vec::new(), Vec::new());
            for r in 0..rings {
                let v = length_m * r as f64 / (rings - 1) as f64;
                for s in 0..=segments {
                    let u = radius_m * span * s as f64 / segments as f64;
                    let (p, n) = placed.point_at(DVec2::new(u, v));
                    positions.push(p.as_vec3().to_array());
                    normals.push(n.as_vec3().to_array());
                    uvs.push([s as f32 / segments as f32, 1.0 - r as f32 / (rings - 1) as f32]);
                }
            }
            let mut indices = Vec::new();
            let w = segments as u32 + 1;
            for s in 0..segments as u32 {
                let (a, b, c, d) = (s, s + 1, w + s, w + s + 1);
                indices.extend_from_slice(&[a, c, b, b, c, d]);
            }
            Mesh::new(PrimitiveTopology::TriangleList, RenderAssetUsages::default())
                .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, positions)
                .with_inserted_attribute(Mesh::ATTRIBUTE_NORMAL, normals)
                .with_inserted_attribute(Mesh::ATTRIBUTE_UV_0, uvs)
                .with_inserted_indices(Indices::U32(indices))
        }
    }
}

fn new_image(nu: usize, nv: usize, data: Vec<u8>) -> Image {
    let mut image = Image::new(
        Extent3d { width: nu.max(1) as u32, height: nv.max(1) as u32, depth_or_array_layers: 1 },
        TextureDimension::D2,
        data,
        TextureFormat::Rgba8UnormSrgb,
        RenderAssetUsages::default(),
    );
    image.sampler = bevy::image::ImageSampler::nearest();
    image
}

/// Makes the heat-map view of every surface that has none, and rebuilds it when the surface's shape or
/// grid changes.
#[allow(clippy::type_complexity)]
fn attach_views(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut images: ResMut<Assets<Image>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    surfaces: Query<
        (Entity, &SpraySurface, &Heightfield, Option<&HasHeatMapView>),
        Or<(Without<HasHeatMapView>, Changed<SpraySurface>)>,
    >,
) {
    for (entity, surface, hf, existing) in &surfaces {
        if let Some(HasHeatMapView(view)) = existing {
            commands.entity(*view).despawn();
        }
        let image = images.add(new_image(hf.nu, hf.nv, heat_map_pixels(hf, hf.max_thickness())));
        let material = materials.add(StandardMaterial {
            base_color: Color::WHITE,
            base_color_texture: Some(image.clone()),
            unlit: true,
            double_sided: true,
            cull_mode: None::<Face>,
            ..Default::default()
        });
        let view = commands
            .spawn((
                Name::new("heat map"),
                HeatMapView { surface: entity, image, material: material.clone(), stale: true },
                Mesh3d(meshes.add(surface_mesh(&surface.shape))),
                MeshMaterial3d(material),
                Transform::default(),
                ChildOf(entity),
            ))
            .id();
        commands.entity(entity).insert(HasHeatMapView(view));
    }
}

/// Redraws the heat maps of surfaces whose heightfield changed, at most `heat_map_hz` times a second.
#[allow(clippy::too_many_arguments)]
fn update_heat_maps(
    time: Res<Time<Real>>,
    settings: Res<RenderSettings>,
    mut clock: ResMut<HeatMapClock>,
    mut scale: ResMut<HeatMapScale>,
    mut images: ResMut<Assets<Image>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    surfaces: Query<(Entity, Option<&Name>, Ref<Heightfield>), With<SpraySurface>>,
    mut views: Query<&mut HeatMapView>,
) {
    // Changes are noted every frame, drawn when the rate allows.
    for mut view in &mut views {
        if surfaces.get(view.surface).is_ok_and(|(_, _, hf)| hf.is_changed()) && !view.stale {
            view.stale = true;
        }
    }
    let now = time.elapsed_secs_f64();
    if now - clock.last_s < 1.0 / settings.heat_map_hz.max(0.1) {
        return;
    }
    clock.last_s = now;
    let mut list: Vec<_> = surfaces.iter().collect();
    list.sort_by_key(|(e, ..)| *e);
    scale.surfaces = list
        .iter()
        .map(|(e, name, hf)| {
            (name.map_or_else(|| format!("surface{}", e.index()), |n| n.to_string()), hf.max_thickness())
        })
        .collect();
    for mut view in &mut views {
        if !view.stale {
            continue;
        }
        let Ok((_, _, hf)) = surfaces.get(view.surface) else { continue };
        view.stale = false;
        let data = heat_map_pixels(&hf, hf.max_thickness());
        if let Some(mut image) = images.get_mut(&view.image) {
            let size = (image.width() as usize, image.height() as usize);
            if size == (hf.nu.max(1), hf.nv.max(1)) {
                image.data = Some(data);
            } else {
                *image = new_image(hf.nu, hf.nv, data);
            }
        }
        // Mark the material changed so the renderer binds the new texture data.
        if let Some(mut material) = materials.get_mut(&view.material) {
            material.base_color_texture = Some(view.image.clone());
        }
    }
}

/// Places the particle markers at (a sample of) the airborne particles.
fn update_particles(
    mut commands: Commands,
    settings: Res<RenderSettings>,
    pool: Res<ParticlePool>,
    clock: Res<SimulationClock>,
    gravity: Res<Gravity>,
    mut assets: ResMut<ParticleAssets>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut markers: Query<(&mut Transform, &mut Visibility), With<ParticleMarker>>,
) {
    if assets.markers.len() < settings.max_particles_shown {
        if assets.markers.is_empty() {
            let s = settings.particle_size_m;
            assets.mesh = meshes.add(Cuboid::new(s, s, s));
            assets.material = materials.add(StandardMaterial {
                base_color: Color::srgb(0.55, 0.52, 0.48),
                emissive: LinearRgba::rgb(0.15, 0.14, 0.13),
                ..Default::default()
            });
        }
        let (mesh, material) = (assets.mesh.clone(), assets.material.clone());
        let missing = settings.max_particles_shown - assets.markers.len();
        for _ in 0..missing {
            let e = commands
                .spawn((
                    Name::new("particle"),
                    ParticleMarker,
                    Mesh3d(mesh.clone()),
                    MeshMaterial3d(material.clone()),
                    Transform::default(),
                    Visibility::Hidden,
                ))
                .id();
            assets.markers.push(e);
        }
        return;
    }
    // Every airborne particle counts, those the forecast holds as well.
    let n = if settings.show_particles { pool.airborne_len() } else { 0 };
    let shown = n.min(assets.markers.len());
    let stride = if shown == 0 { 1.0 } else { n as f64 / shown as f64 };
    let mut states = pool.airborne_states(clock.time_s, gravity.0).enumerate();
    for (k, &e) in assets.markers.iter().enumerate() {
        let Ok((mut transform, mut visibility)) = markers.get_mut(e) else { continue };
        // With a stride of at least one the indices rise, so one pass over the particles finds them all.
        let i = ((k as f64 * stride) as usize).min(n.saturating_sub(1));
        if k < shown
            && let Some((_, (p, _))) = states.find(|&(j, _)| j >= i)
        {
            transform.translation = Vec3::new(p.x as f32, p.y as f32, p.z as f32);
            visibility.set_if_neq(Visibility::Inherited);
        } else {
            visibility.set_if_neq(Visibility::Hidden);
        }
    }
}

/// The outline view of a surface's targets (on the child entity that draws it).
#[derive(Component, Clone, Debug)]
pub struct TargetOutline;

/// Points to a surface's target outline view.
#[derive(Component, Clone, Debug)]
pub struct HasTargetOutline(pub Entity);

/// How far off the surface, on either side, target outlines are drawn (clear of the heat map).
const OUTLINE_OFFSET_M: f64 = 0.004;

/// The outline of `rect` on a surface of `shape`, as line segments in the surface's local frame, drawn a
/// little off both sides of it.
pub fn target_outline_segments(shape: &SurfaceShape, rect: &crate::physics::geometry::UvRect) -> Vec<Vec3> {
    let extent = shape.extent();
    let local = |uv: DVec2, side: f64| -> Vec3 {
        let p = match *shape {
            SurfaceShape::Rectangle { .. } => {
                bevy::math::DVec3::new(uv.x - 0.5 * extent.x, uv.y - 0.5 * extent.y, side * OUTLINE_OFFSET_M)
            }
            SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
                let theta = arc_deg.0.to_radians() + uv.x / radius_m;
                let r = radius_m + side * OUTLINE_OFFSET_M;
                bevy::math::DVec3::new(r * theta.cos(), uv.y - 0.5 * length_m, -r * theta.sin())
            }
        };
        p.as_vec3()
    };
    // Edges along u are curved on a cylinder: cut into pieces of at most 5 degrees.
    let pieces_u = match *shape {
        SurfaceShape::Cylinder { radius_m, .. } => {
            (((rect.max.x - rect.min.x) / radius_m).to_degrees() / 5.0).ceil().max(1.0) as usize
        }
        SurfaceShape::Rectangle { .. } => 1,
    };
    let (a, b) = (rect.min, rect.max);
    let mut edges: Vec<(DVec2, DVec2)> = Vec::new();
    for k in 0..pieces_u {
        let (u0, u1) =
            (a.x + (b.x - a.x) * k as f64 / pieces_u as f64, a.x + (b.x - a.x) * (k + 1) as f64 / pieces_u as f64);
        edges.push((DVec2::new(u0, a.y), DVec2::new(u1, a.y)));
        edges.push((DVec2::new(u0, b.y), DVec2::new(u1, b.y)));
    }
    edges.push((DVec2::new(a.x, a.y), DVec2::new(a.x, b.y)));
    edges.push((DVec2::new(b.x, a.y), DVec2::new(b.x, b.y)));
    let mut points = Vec::with_capacity(edges.len() * 4);
    for side in [1.0, -1.0] {
        for &(p, q) in &edges {
            points.push(local(p, side));
            points.push(local(q, side));
        }
    }
    points
}

/// Draws the outline of every declared target on its surface, and redraws it when the targets or the
/// surface change.
#[allow(clippy::type_complexity)]
fn attach_target_outlines(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    surfaces: Query<
        (Entity, &SpraySurface, &crate::targets::SprayTargets, Option<&HasTargetOutline>),
        Or<(Without<HasTargetOutline>, Changed<SpraySurface>, Changed<crate::targets::SprayTargets>)>,
    >,
) {
    for (entity, surface, targets, existing) in &surfaces {
        if let Some(HasTargetOutline(view)) = existing {
            commands.entity(*view).despawn();
        }
        let points: Vec<Vec3> = targets
            .0
            .iter()
            .filter_map(|t| t.region.uv_rect(&surface.shape).ok())
            .flat_map(|rect| target_outline_segments(&surface.shape, &rect))
            .collect();
        let mesh = Mesh::new(PrimitiveTopology::LineList, RenderAssetUsages::default())
            .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, points);
        let material = materials.add(StandardMaterial {
            base_color: Color::srgb(1.0, 0.15, 0.85),
            unlit: true,
            ..Default::default()
        });
        let view = commands
            .spawn((
                Name::new("target outlines"),
                TargetOutline,
                Mesh3d(meshes.add(mesh)),
                MeshMaterial3d(material),
                Transform::default(),
                ChildOf(entity),
            ))
            .id();
        commands.entity(entity).insert(HasTargetOutline(view));
    }
}

/// Heat maps on the surfaces and the particle view.
pub struct ShotcreteRenderPlugin;

impl Plugin for ShotcreteRenderPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<RenderSettings>()
            .init_resource::<HeatMapScale>()
            .init_resource::<HeatMapClock>()
            .init_resource::<ParticleAssets>()
            .add_systems(Update, (attach_views, attach_target_outlines))
            .add_systems(PostUpdate, (update_heat_maps, update_particles).after(crate::schedule::drive_simulation));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_map_pixels_match_the_exported_colours_top_row_first() {
        let mut hf = Heightfield::new(DVec2::new(0.3, 0.2), 0.1);
        hf.thickness[hf.nu] = 0.02; // i = 0, j = 1: the top row
        let px = heat_map_pixels(&hf, 0.02);
        assert_eq!(&px[0..3], &crate::export::colour(1.0));
        assert_eq!(&px[(hf.nu * 4)..(hf.nu * 4 + 3)], &crate::export::colour(0.0));
    }
}
