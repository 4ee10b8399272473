<annotation>
  <filename>h0102_KRS.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>175</xmin><ymin>200</ymin><xmax>184</xmax><ymax>222</ymax></bndbox></object>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>46</xmin><ymin>44</ymin><xmax>58</xmax><ymax>68</ymax></bndbox></object>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>186</xmin><ymin>18</ymin><xmax>192</xmax><ymax>31</ymax></bndbox></object>
</annotation>
