"""jaxsc.render: images of meshes, on the CPU.

  raycast   Renderer: z-depth and normal images of meshes (Embree), the
            composite of several renders
"""
