// femsand bundled mesh: unit disk centred at (0,0), radius 1.
// Whole boundary is "open" (grains leave freely). Mesh size h = 0.04.
// Regenerate: gmsh disk.geo -2 -format msh41 -o disk.msh
h = 0.04;
Mesh.MeshSizeMin = h;
Mesh.MeshSizeMax = h;
Mesh.ElementOrder = 1;
Mesh.RecombineAll = 0;
Mesh.Algorithm = 6;          // Frontal-Delaunay

Point(1) = {0, 0, 0, h};     // centre
Point(2) = {1, 0, 0, h};
Point(3) = {0, 1, 0, h};
Point(4) = {-1, 0, 0, h};
Point(5) = {0, -1, 0, h};

Circle(1) = {2, 1, 3};
Circle(2) = {3, 1, 4};
Circle(3) = {4, 1, 5};
Circle(4) = {5, 1, 2};

Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};

Physical Curve("open") = {1, 2, 3, 4};
Physical Surface("domain") = {1};
