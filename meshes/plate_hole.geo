// femsand bundled mesh: box with a drain.
// Square [-1,1]x[-1,1] with a circular hole of radius 0.25 at the centre.
// Outer square edges are "wall"; the hole boundary is "open" (grains fall
// through the drain). Mesh size h = 0.05, refined to h_hole = 0.025 on the
// hole (size interpolated linearly from the points in between).
// Regenerate: gmsh plate_hole.geo -2 -format msh41 -o plate_hole.msh
h = 0.05;
h_hole = 0.025;
r = 0.25;
Mesh.MeshSizeMin = h_hole;
Mesh.MeshSizeMax = h;
Mesh.ElementOrder = 1;
Mesh.RecombineAll = 0;
Mesh.Algorithm = 6;

// outer square
Point(1) = {-1, -1, 0, h};
Point(2) = { 1, -1, 0, h};
Point(3) = { 1,  1, 0, h};
Point(4) = {-1,  1, 0, h};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};

// hole (drain)
Point(5) = {0, 0, 0, h_hole};   // centre
Point(6) = { r, 0, 0, h_hole};
Point(7) = {0,  r, 0, h_hole};
Point(8) = {-r, 0, 0, h_hole};
Point(9) = {0, -r, 0, h_hole};
Circle(5) = {6, 5, 7};
Circle(6) = {7, 5, 8};
Circle(7) = {8, 5, 9};
Circle(8) = {9, 5, 6};

Curve Loop(1) = {1, 2, 3, 4};
Curve Loop(2) = {5, 6, 7, 8};
Plane Surface(1) = {1, 2};

Physical Curve("wall") = {1, 2, 3, 4};
Physical Curve("open") = {5, 6, 7, 8};
Physical Surface("domain") = {1};
