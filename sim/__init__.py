"""The MuJoCo world: scene, scenarios, sensors, rendering and derived events."""
