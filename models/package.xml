<?xml version="1.0"?>
<package format="2">
  <name>drake_inhand_models</name>
  <version>0.1.0</version>
  <description>Object and scene models of drake_inhand (in-hand object pose estimation in Drake).</description>
  <maintainer email="drake-inhand@example.com">drake_inhand developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
