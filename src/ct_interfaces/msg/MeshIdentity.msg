# Which object mesh a contact series refers to, so a consumer can check it holds the same mesh.

string uri              # where the mesh was read from: a file path or a file:// / package:// URI
uint32 vertex_count
uint32 face_count
string content_hash     # "sha256:" + hex digest of the vertex positions (float64, metres) and faces (int64)
