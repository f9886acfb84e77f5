// femsand bundled mesh: bin [0,2]x[0,1] seen from above.
// Walls ("wall") at x=0, x=2 and y=0; the top side y=1 is "open"
// (material spills out there). Mesh size h = 0.05.
// Regenerate: gmsh bin.geo -2 -format msh41 -o bin.msh
//             gmsh bin.geo -2 -format msh22 -o bin_v22.msh
h = 0.05;
Mesh.MeshSizeMin = h;
Mesh.MeshSizeMax = h;
Mesh.ElementOrder = 1;
Mesh.RecombineAll = 0;
Mesh.Algorithm = 6;

Point(1) = {0, 0, 0, h};
Point(2) = {2, 0, 0, h};
Point(3) = {2, 1, 0, h};
Point(4) = {0, 1, 0, h};

Line(1) = {1, 2};   // bottom y=0  -> wall
Line(2) = {2, 3};   // right  x=2  -> wall
Line(3) = {3, 4};   // top    y=1  -> open
Line(4) = {4, 1};   // left   x=0  -> wall

Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};

Physical Curve("open") = {3};
Physical Curve("wall") = {1, 2, 4};
Physical Surface("domain") = {1};
