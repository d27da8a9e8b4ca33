"""The embedded demo scene: a seeded procedural room in the OpenYOLO3D Replica layout.

Import light: use ``from nvsmask3d.demo.generate import DemoSceneConfig, generate_demo_scene``.
"""
