"""jaxsc.meshing: from a query function to meshes, with no model code.

  chunks            query_in_chunks: fixed-size chunks, one compilation
  grid              VoxelGrid, evaluate_grid: dense voxel-centre grids
  multiresolution   evaluate_multires: refine only near a level set (MISE)
  mesh              Mesh: vertices and faces, no trimesh (the CLI's path)
  marching          extract (a Mesh), extract_mesh (a trimesh): marching
                    cubes in the grid's frame
  components        filter_components, keep_largest (numpy union-find)
  regions           extract_occupied, extract_uncertain
  export            write_mesh, write_scene (GLB with a translucent region),
                    written without trimesh
"""
