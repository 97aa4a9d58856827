//! [`ShotcretePlugins`]: the schedule and every stage's plugin, in the order their systems are added.

use bevy::app::{PluginGroup, PluginGroupBuilder};

use crate::flight_plan::FlightPlanPlugin;
use crate::schedule::ShotcreteSchedulePlugin;
use crate::stages::{
    CollidePlugin, DepositPlugin, DetachPlugin, EmitPlugin, IntegratePlugin, PreparePlugin, RetirePlugin,
};
use crate::targets::TargetsPlugin;

/// All of the simulation's plugins. Leave out [`FlightPlanPlugin`] to run every scene step by step.
pub struct ShotcretePlugins;

impl PluginGroup for ShotcretePlugins {
    fn build(self) -> PluginGroupBuilder {
        PluginGroupBuilder::start::<Self>()
            .add(ShotcreteSchedulePlugin)
            .add(PreparePlugin)
            .add(EmitPlugin)
            .add(IntegratePlugin)
            .add(CollidePlugin)
            .add(DepositPlugin)
            .add(FlightPlanPlugin)
            .add(DetachPlugin)
            .add(RetirePlugin)
            .add(TargetsPlugin)
    }
}
