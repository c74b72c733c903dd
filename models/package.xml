<?xml version="1.0"?>
<package format="2">
  <name>kiip_hsr</name>
  <version>0.1.0</version>
  <description>
    Toyota HSR-B (hsrb4s) kinematics with primitive geometry (boxes and cylinders, no meshes) for the
    kiip_drake Drake simulation: hsr.urdf.
  </description>
  <maintainer email="kiip_drake@example.com">kiip_drake</maintainer>
  <license>BSD-3-Clause</license>
</package>
