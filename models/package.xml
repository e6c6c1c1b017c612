<?xml version="1.0"?>
<package format="2">
  <name>multisupport_models</name>
  <version>0.1.0</version>
  <description>Talos (derived from example-robot-data's talos_data, Apache-2.0) and the task
    scenes of the multi-support manipulation project.</description>
  <maintainer email="noreply@example.org">talos-multisupport</maintainer>
  <license>Apache-2.0 (talos/), BSD-3-Clause (scenes)</license>
</package>
