// Swagger UI on this API's own OpenAPI document (the files come with the project: no CDN)
window.ui = SwaggerUIBundle({ url: "/openapi.json", dom_id: "#swagger-ui", deepLinking: true });
