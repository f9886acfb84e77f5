// femsand bundled mesh: L-shaped table, [0,2]x[0,2] minus [1,2]x[1,2].
// The two edges of the re-entrant corner (x=1, 1<=y<=2 and y=1, 1<=x<=2)
// are "wall"; all other edges are "open". Mesh size h = 0.05.
// Regenerate: gmsh lshape.geo -2 -format msh41 -o lshape.msh
h = 0.05;
Mesh.MeshSizeMin = h;
Mesh.MeshSizeMax = h;
Mesh.ElementOrder = 1;
Mesh.RecombineAll = 0;
Mesh.Algorithm = 6;

Point(1) = {0, 0, 0, h};
Point(2) = {2, 0, 0, h};
Point(3) = {2, 1, 0, h};
Point(4) = {1, 1, 0, h};   // re-entrant corner
Point(5) = {1, 2, 0, h};
Point(6) = {0, 2, 0, h};

Line(1) = {1, 2};   // y=0, 0<=x<=2   -> open
Line(2) = {2, 3};   // x=2, 0<=y<=1   -> open
Line(3) = {3, 4};   // y=1, 1<=x<=2   -> wall
Line(4) = {4, 5};   // x=1, 1<=y<=2   -> wall
Line(5) = {5, 6};   // y=2, 0<=x<=1   -> open
Line(6) = {6, 1};   // x=0, 0<=y<=2   -> open

Curve Loop(1) = {1, 2, 3, 4, 5, 6};
Plane Surface(1) = {1};

Physical Curve("open") = {1, 2, 5, 6};
Physical Curve("wall") = {3, 4};
Physical Surface("domain") = {1};
