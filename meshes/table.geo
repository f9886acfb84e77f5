// femsand bundled mesh: square table [-1,1]x[-1,1].
// Whole boundary is "open" (grains fall off every edge). Mesh size h = 0.05.
// Regenerate: gmsh table.geo -2 -format msh41 -o table.msh
h = 0.05;
Mesh.MeshSizeMin = h;
Mesh.MeshSizeMax = h;
Mesh.ElementOrder = 1;
Mesh.RecombineAll = 0;
Mesh.Algorithm = 6;

Point(1) = {-1, -1, 0, h};
Point(2) = { 1, -1, 0, h};
Point(3) = { 1,  1, 0, h};
Point(4) = {-1,  1, 0, h};

Line(1) = {1, 2};   // bottom y=-1
Line(2) = {2, 3};   // right  x=1
Line(3) = {3, 4};   // top    y=1
Line(4) = {4, 1};   // left   x=-1

Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};

Physical Curve("open") = {1, 2, 3, 4};
Physical Surface("domain") = {1};
