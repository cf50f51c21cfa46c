//! Simulation: arena, snake (rapier2d), gait and commands, overhead camera, episodes, and the farm that runs
//! them in parallel and hands frames to the recording writer.
