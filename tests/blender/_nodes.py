"""Geometry Nodes probes the Blender tests read evaluated geometry through (tests/blender, marker ``blender``)."""

from __future__ import annotations


def probe(bpy, name: str, points=(), source=None):
    """A mesh object of ``points`` with a Geometry Nodes modifier whose empty tree is returned with it:
    ``(object, tree, group input, group output, Object Info of source)`` (Object Info in ``ORIGINAL``
    space: ``source``'s geometry in its own coordinates, as the probe's points are)."""
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(p) for p in points], [], [])
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    info = ng.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = source
    info.transform_space = "ORIGINAL"
    ob.modifiers.new(name, "NODES").node_group = ng
    return ob, ng, gin, gout, info
